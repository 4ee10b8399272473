"""Errors meant for people: each names the file (and line or id) and what to do."""

from __future__ import annotations


class FlyposeError(Exception):
    """A problem with the user's input; the CLI prints it on one line and exits non-zero."""

    exit_code = 2


class StrictModeError(FlyposeError):
    """Raised by --strict at the first problem a lenient run would only have recorded."""

    exit_code = 1
