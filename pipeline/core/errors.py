"""The one error family the pipeline raises for bad input.

The CLI turns these into a one-line message and a non-zero exit, never a traceback, so
every message must say which file (and line or item) is wrong and what is wrong with it.
"""

from __future__ import annotations

import os


class PipelineError(Exception):
    """Bad input or an impossible request, explained for the user."""


class FileFormatError(PipelineError):
    """A file that cannot be read as what it claims to be."""

    def __init__(self, path, message: str, line: int | None = None):
        self.path = os.fspath(path) if path is not None else "<input>"
        self.line = line
        self.reason = message
        where = self.path if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {message}")
