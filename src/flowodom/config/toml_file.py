"""TOML files and values as every configuration input reads them: one line for a file that is
missing, special, binary or malformed, and for TOML past the parser's limits."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from ..atomic import special_kind
from ..errors import ConfigError


def read_toml(path: str | Path, what: str = "config file") -> dict[str, Any]:
    """A TOML file as a dict; ConfigError in one line for a missing, unreadable, binary or
    malformed file, a special file (a pipe would block, /dev/zero never end), or one past
    the parser's limits (integers over 4300 digits, nesting hundreds deep). `what` names the
    file in the message."""
    p = Path(path)
    kind = special_kind(p)
    if kind is not None:
        raise ConfigError(str(p), f"is {kind}, not a TOML file")
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(str(p), f"{what} not found") from None
    except IsADirectoryError:
        raise ConfigError(str(p), "is a directory, not a TOML file") from None
    except OSError as e:
        raise ConfigError(str(p), f"cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(str(p), "not a TOML file (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(p), f"not valid TOML: {e}") from None
    except (ValueError, RecursionError) as e:
        raise ConfigError(str(p), toml_limit(e)) from None


def toml_limit(e: BaseException) -> str:
    """What a TOML text beyond the parser's limits has (a ValueError or RecursionError)."""
    if isinstance(e, RecursionError):
        return "not valid TOML: arrays or tables nested too deep"
    return f"not valid TOML: {cut(str(e))}"


def cut(text: str, n: int = 60) -> str:
    return text if len(text) <= n else f"{text[:n]}... ({len(text)} characters)"
