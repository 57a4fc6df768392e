"""Command-line parsing shared by every tool: argparse that raises instead of printing and exiting,
so each tool's ``main(argv) -> int`` decides the exit code (2 for bad arguments) and the message."""

from __future__ import annotations

import argparse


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
