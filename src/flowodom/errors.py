"""Errors that the command line turns into one line and exit status 2."""

from __future__ import annotations


class FlowodomError(Exception):
    """Base class: a problem with what the user gave us, reported without a traceback."""


class InputError(FlowodomError):
    """A file, stream or value that cannot be used, with where it is (file, row/message, field)."""

    def __init__(
        self,
        source: str,
        message: str,
        *,
        row: int | None = None,
        field: str | None = None,
        row_name: str = "row",
    ) -> None:
        where = [source]
        if row is not None:
            where.append(f"{row_name} {row}")
        if field is not None:
            where.append(f"field '{field}'")
        super().__init__(f"{', '.join(where)}: {message}")
        self.source = source
        self.row = row
        self.field = field


class ConfigError(FlowodomError):
    """An unknown or ill-typed configuration key."""


class FlowodomWarning(UserWarning):
    """Something the user should know about a result (a calibration fallback, a gap), issued
    through Python's `warnings` by the library; the command line prints it once itself."""
