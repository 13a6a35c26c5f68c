"""The one exception the harness's checks raise (a leaf module: every other imports it)."""


class UsageError(Exception):
    """Bad command-line input: reported as one line, exit code 2."""
