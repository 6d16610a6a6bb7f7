"""The octree working set on the host (SPEC §5): node keys, the cut, the spatial index, visibility feedback, the brick cache, the asynchronous loader and the device atlas."""
