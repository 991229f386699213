"""Small terminal helpers shared by the subcommands: progress lines, tables, JSON output."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, NoReturn, TextIO


class Progress:
    """A progress line on stderr: redrawn in place on a terminal, every 25 % otherwise."""

    def __init__(self, label: str, stream: TextIO | None = None, quiet: bool = False) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = self.stream.isatty()
        self._last_quarter = -1

    def __call__(self, done: int, total: int) -> None:
        if self.quiet or total <= 0:
            return
        frac = done / total
        if self.tty:
            bar = "#" * int(30 * frac)
            self.stream.write(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}%")
            if done >= total:
                self.stream.write("\n")
            self.stream.flush()
        else:
            quarter = int(4 * frac)
            if quarter != self._last_quarter:
                self._last_quarter = quarter
                self.stream.write(f"{self.label}: {100 * frac:.0f}%\n")
                self.stream.flush()


def table(headers: list[str], rows: list[list[Any]]) -> str:
    """A plain text table, columns padded to their widest cell."""
    cells = [headers] + [[_fmt(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def write_json(path: str | os.PathLike[str], data: Any) -> Path:
    """Write JSON atomically (temp file + rename), so a crash never leaves half a file."""
    out = Path(path)
    if str(out) == "-":
        json.dump(data, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return out
    return write_text_atomic(out, json.dumps(data, indent=2) + "\n")


def json_written(path: str | os.PathLike[str], data: Any) -> list[Path]:
    """write_json, as the list of files it wrote (none when the path is '-', stdout)."""
    out = write_json(path, data)
    return [] if str(out) == "-" else [out]


def report_written(paths: list[Path]) -> int:
    """Name each file a command wrote, on stderr (stdout may carry its JSON); exit status 0."""
    for p in paths:
        print(f"wrote {p}", file=sys.stderr)
    return 0


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write a text file atomically: a temp file beside it, then a rename."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def error(prog: str, message: str) -> int:
    """Print one clear line and return the exit code for errors."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump): `<prog>: error: <what is wrong>`, exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")
