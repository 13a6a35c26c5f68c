"""The one exception the harness's checks raise, and the guard every script's ``main`` runs its
body in (a leaf module: every other imports it)."""

import sys


class UsageError(Exception):
    """Bad command-line input: reported as one line, exit code 2."""


def guard(script: str, body, argv=None) -> int:
    """Every script's ``main``: ``body(argv)`` (default: the command line), with bad input
    (a ``UsageError`` from anywhere in it) answered as one line ``SCRIPT: error: ...`` on stderr
    and exit code 2, never a traceback; output piped into a reader that stops early (``| head``)
    ends it quietly, as it does for other command-line tools."""
    try:
        return body(sys.argv[1:] if argv is None else list(argv))
    except UsageError as e:
        print(f"{script}: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        import os
        # stdout's reader is gone: point it at /dev/null so the interpreter's flush at exit
        # does not raise again (Python's documented recipe)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, what a shell reports for a tool killed by it
