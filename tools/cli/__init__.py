"""The ``hilrt`` command line: one module per sub-command (argument parsing only)."""
