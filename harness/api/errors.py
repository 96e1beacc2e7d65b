"""Errors the CLI turns into one clear line and a non-zero exit code."""

from __future__ import annotations


class HarnessError(Exception):
    """A user-facing error: the message is printed as one line, the process exits with `exit_code`."""

    exit_code = 1

    def __init__(self, message: str, exit_code: int | None = None) -> None:
        super().__init__(message)
        if exit_code is not None:
            self.exit_code = exit_code


class UsageError(HarnessError):
    """Bad input from the user (unknown name, value out of range, malformed override)."""

    exit_code = 2
