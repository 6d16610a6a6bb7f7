"""User-facing errors.

Every entry point raises :class:`LfsimError` for bad input; the CLI prints its message as one line
and exits with status 2. The message says what is wrong and how to fix it.
"""


class LfsimError(Exception):
    """A problem with what the user gave lfsim (file, store, config, parameter)."""
