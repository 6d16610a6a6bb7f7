"""Subcommands of the ``lfsim`` command line, one module each (``add_parser(subparsers)``)."""
