"""Errors that the command line turns into one line and exit status 2."""

from __future__ import annotations

import re
from typing import Any


def one_line(text: str, limit: int | None = None) -> str:
    """`text` on one line (line breaks and the indentation after them become one space),
    cut to `limit` characters: third-party messages embed whole message definitions or YAML
    excerpts, and an error is one line."""
    flat = re.sub(r"\s*[\r\n]+\s*", " ", text).strip()
    if limit is not None and len(flat) > limit:
        flat = flat[: limit - 3].rstrip() + "..."
    return flat


def describe(e: BaseException, limit: int = 160) -> str:
    """A third-party exception as a short phrase: its type and its message, on one line."""
    if isinstance(e, MemoryError):
        return "MemoryError (a damaged length field asks for more memory than there is)"
    text = one_line(str(e), limit)
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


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
        super().__init__(one_line(f"{', '.join(where)}: {message}"))
        self.source = source
        self.message = message
        self.row = row
        self.field = field
        self.row_name = row_name

    def __reduce__(self) -> Any:
        # Rebuilt from its parts (a Dask worker's error reaches the client pickled): `args`
        # holds only the joined line.
        kw = {"row": self.row, "field": self.field, "row_name": self.row_name}
        return (_rebuild, (type(self), (self.source, self.message), kw))


class SplitError(InputError):
    """A sample the streaming estimator refused because it ends a split (`gaps.on_split =
    error`): every later sample would be refused too, so the live path stops on it."""


class OutputError(FlowodomError, OSError):
    """An output path that cannot be written whole, or that would overwrite an input. An
    OSError too: callers that shrug off a failed write (a read-only cache) keep doing so."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(one_line(f"{path}: {message}"))
        self.path = path


class ConfigError(FlowodomError):
    """An unknown, ill-typed or impossible configuration key or command-line value, with where
    it was given: a file, `--set KEY=VALUE`, an option (`--seeds 0-x`). The source is required
    so that no message can name only the key: a key set in one of several files is found by
    its file (`Config.set_by` says which one set a key)."""

    def __init__(self, source: str, message: str, *, key: str | None = None) -> None:
        super().__init__(one_line(f"{source}: {message}"))
        self.source = source
        self.message = message
        self.key = key

    def __reduce__(self) -> Any:
        return (_rebuild, (type(self), (self.source, self.message), {"key": self.key}))


def _rebuild(kind: type[Exception], args: tuple[Any, ...], kw: dict[str, Any]) -> Exception:
    """An error made again from its constructor's arguments (unpickling)."""
    return kind(*args, **kw)


class FlowodomWarning(UserWarning):
    """Something the user should know about a result (a calibration fallback, a gap), issued
    through Python's `warnings` by the library; the command line prints it once itself."""
