"""Exceptions with messages that name the file, line or image and what is wrong."""

from __future__ import annotations

from pathlib import Path


class RefposeError(Exception):
    """Base class of refpose's own errors (always with a message meant for a person)."""


class InputError(RefposeError, ValueError):
    """Bad input data: a malformed file, a missing image, an unknown camera model, ...

    ``str(err)`` reads ``<path>:<line>: <problem>`` (or ``<path>: <problem>`` without a line).
    """

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.path = None if path is None else str(path)
        self.line = line
        self.problem = message
        where = ""
        if self.path is not None:
            where = self.path + (f":{line}" if line is not None else "") + ": "
        super().__init__(where + message)


class ConfigError(RefposeError):
    """A configuration value is missing, misspelled or of the wrong type."""
