"""Exit codes of the command line."""

EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3
