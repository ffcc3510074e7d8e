"""Errors raised by the recorders and loaders."""
from __future__ import annotations


class RecordingError(RuntimeError):
    """The recorder could not write (the background writer failed, or it was used after close)."""


class RecordingFormatError(ValueError):
    """A file is not a readable cellenv recording: foreign, truncated or corrupt.

    The message always starts with the file's path.
    """

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
