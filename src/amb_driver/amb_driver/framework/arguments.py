"""Command-line parsing shared by every tool: argparse that raises instead of printing and exiting,
so each tool's ``main(argv) -> int`` decides the exit code (2 for bad arguments) and the message."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable


class UsageError(Exception):
    """Bad command-line arguments or unusable input files (exit code 2)."""

    def __init__(self, message: str, prog: str | None = None) -> None:
        super().__init__(message)
        self.prog = prog

    def report(self, default_prog: str) -> str:
        """``PROG: error: MESSAGE``, naming the (sub)command whose parser raised it."""
        return f"{self.prog or default_prog}: error: {self}"


class CliParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors raise UsageError; use it for sub-parsers too."""

    def error(self, message: str):  # type: ignore[override]
        raise UsageError(message, self.prog)


def run_command(prog: str, command: Callable[[], int], *, bad_input: tuple[type[Exception], ...] = (),
                failures: tuple[type[Exception], ...] = ()) -> int:
    """A tool's ``main``: ``command()``'s exit code, or the error on stderr as ``PROG: ...`` and exit
    code 2 for a UsageError or one of ``bad_input`` (nothing was started), 1 for one of ``failures``
    (the work itself failed)."""
    try:
        return command()
    except UsageError as err:
        print(err.report(prog), file=sys.stderr)
        return 2
    except bad_input as err:
        print(f"{prog}: {err}", file=sys.stderr)
        return 2
    except failures as err:
        print(f"{prog}: {err}", file=sys.stderr)
        return 1
