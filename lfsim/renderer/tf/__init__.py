"""Transfer functions and their pre-integration (SPEC §3, Eq. 2): the piecewise-linear functions, the pre-integrated tables, emptiness masks, and the presets."""
