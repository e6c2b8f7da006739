"""The one failure policy of every `ct-*` command: an expected failure is one `error:` line and exit 2.

Bad files, bad values, missing folders and refused limits raise ValueError (every error class of
the suite is one), OSError or RuntimeError (hardware, bags); they end the command with
`<prog>: error: <message>` on stderr and exit code 2, as argparse does for bad arguments, never
with a traceback. Anything else is a bug and keeps its traceback. ROS-free.
"""
from __future__ import annotations

import sys
from collections.abc import Callable

EXIT_BAD_INPUT = 2
EXPECTED_FAILURES = (ValueError, OSError, RuntimeError, MemoryError)


def describe(exc: BaseException) -> str:
    """One line saying what went wrong (an OSError as 'file: reason', a MemoryError as out of memory)."""
    if isinstance(exc, MemoryError):
        return "out of memory (the input asks for more than this machine has)"
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.filename}: {exc.strerror}" if exc.filename else exc.strerror
    text = str(exc) or type(exc).__name__
    return " ".join(part.strip() for part in text.splitlines() if part.strip())


def run_command(prog: str, body: Callable[[], int | None]) -> int:
    """Run a command's body; its exit code, or 2 after one `prog: error: ...` line for an expected failure."""
    try:
        return int(body() or 0)
    except EXPECTED_FAILURES as exc:
        print(f"{prog}: error: {describe(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
