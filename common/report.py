"""What every suite and investigation script does last: name the command that made its report,
write the report where asked (atomically) and print it."""
from __future__ import annotations

import shlex
import sys
from pathlib import Path

from common.files import atomic_write_text

ROOT = Path(__file__).resolve().parents[1]


def command_line(script: str, argv: list[str] | None = None) -> str:
    """`python benchmarks/NAME.py ARGS`: how to run `script` (a file, usually `__file__`) again with
    `argv` (None: this process's arguments)."""
    path = Path(script).resolve()
    shown = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    return f"python {shown} " + shlex.join(sys.argv[1:] if argv is None else argv)


def publish(text: str, *paths: str | Path | None) -> int:
    """Write `text` to every path given (None: skipped), print it, and return 0 (the exit code)."""
    for path in paths:
        if path:
            atomic_write_text(Path(path), text)
    print(text)
    return 0


def fail(error) -> int:
    """Say `error` on one line of stderr (`error: ...`) and return 2, a command line's exit for bad input."""
    print(f"error: {error}", file=sys.stderr)
    return 2
