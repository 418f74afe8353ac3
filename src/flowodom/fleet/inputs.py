"""The logs of `batch` and `tune`: names for their result directories, and on the worker the
log read with its configuration and the reference it is judged against."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError, InputError
from . import engine
from .engine import Config, Fragment

if TYPE_CHECKING:
    from ..log import Log, ReferenceStream


@dataclass(frozen=True)
class LogSource:
    """A log as a worker finds it: path or URL, result name, the user's configuration
    fragments (--config, --set), where its reference comes from, the reading policy."""

    url: str
    name: str
    fragments: tuple[Fragment, ...] = ()
    reference_from: str | None = None  # may hold {log} and {name}
    allow_truncated: bool = False

    def reference_url(self) -> str | None:
        if self.reference_from is None:
            return None
        return self.reference_from.format(log=self.url, name=self.name)


@dataclass(frozen=True)
class Loaded:
    """A log read on the worker, its configuration (defaults < meta < fragments) and its
    reference: the simulator's truth.csv beside it (exact), the --reference-from source
    (attached to the log), or the log's own; None without any."""

    log: Log
    cfg: Config
    reference: ReferenceStream | None
    against: str | None
    exact: bool

    def evaluation_config(self, cfg: Config) -> Config:
        """`cfg` for evaluation: without reference noise against an exact truth."""
        return engine.derive(cfg, engine.EXACT_REFERENCE) if self.exact else cfg


def digests(src: LogSource, path: Path) -> tuple[str, str | None]:
    """Content hashes of the log and of its --reference-from source."""
    ref = src.reference_url()
    if ref is None:
        return engine.content_hash(path), None
    with engine.fetched(ref) as rp:
        return engine.content_hash(path), engine.content_hash(rp)


def meta(path: Path) -> dict[str, Any] | None:
    """A log directory's meta.toml, read alone (before the log, for the task's hash); None
    for a recording (its reader's meta names only what ships with flowodom) or a meta.toml
    the run will refuse."""
    from ..io.logdir import log_dir_meta

    if not (path / "meta.toml").is_file():
        return None
    try:
        return log_dir_meta(path)
    except (InputError, ConfigError):
        return None


def load(src: LogSource, path: Path) -> Loaded:
    """Read the log at `path` (the local copy of `src.url`) with its reference."""
    from ..evaluate.reference import truth_beside
    from ..io import ReadOptions, read_log

    base = engine.config(None, src.fragments)  # [topics] choose what a recording feeds
    log = read_log(path, ReadOptions.from_config(base, src.allow_truncated))
    cfg = engine.config(log.meta, src.fragments, meta_source=f"{log.source}/meta.toml")
    ref_url = src.reference_url()
    if ref_url is not None:
        ref = engine.read_reference_source(ref_url)
        return Loaded(dataclasses.replace(log, reference=ref), cfg, ref, ref_url, False)
    # The simulator's truth.csv beside a log first (the rule of `evaluate.reference.Judge`).
    truth = truth_beside(path)
    if truth is not None:
        return Loaded(log, cfg, truth, "truth.csv", True)
    against = "the log's reference" if log.reference is not None else None
    return Loaded(log, cfg, log.reference, against, False)


def check_sources(urls: Sequence[str]) -> None:
    """Local logs must exist (URLs are tried by the workers)."""
    if not urls:
        raise InputError("fleet", "no log given")
    for s in urls:
        if not engine.is_url(s) and not engine.local_path(s).exists():
            raise InputError(s, "no such file or directory")


def _stem(url: str) -> tuple[str, str]:
    """(parent, name) of a path or URL; a file's extension is dropped from its name."""
    if not engine.is_url(url):  # 'logs/a/..' is named as 'logs' is, '..' by what it is
        url = os.path.normpath(engine.local_path(url))
        if os.path.basename(url) in (".", ".."):
            url = os.path.abspath(url)
    parts = url.rstrip("/").split("/")
    name = parts[-1] or "log"
    parent = parts[-2] if len(parts) > 1 else ""
    is_file = engine.is_url(url) or engine.local_path(url).is_file()
    if is_file and "." in name[1:]:
        name = name.rsplit(".", 1)[0]
    return parent, name


def log_names(urls: Sequence[str]) -> list[str]:
    """A directory name per log: its own name, with its parent's where two logs share one,
    and a counter where that is not enough. Deterministic, so a resumed batch finds its
    results."""
    stems = [_stem(s) for s in urls]
    names = [n for _, n in stems]
    names = [f"{p}-{n}" if names.count(n) > 1 and p else n for (p, n) in stems]
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(engine.path_name(n if names.count(n) == 1 else f"{n}-{seen[n]}"))
    return out


def sources(
    urls: Sequence[str],
    fragments: Sequence[Fragment] = (),
    reference_from: str | None = None,
    allow_truncated: bool = False,
) -> list[LogSource]:
    """The checked sources of a command, named."""
    check_sources(urls)
    engine.check_fragments(fragments)
    if reference_from is not None:
        try:
            reference_from.format(log="x", name="x")
        except (IndexError, KeyError, ValueError, AttributeError) as e:
            raise ConfigError(
                f"--reference-from {reference_from!r}",
                f"{{log}} and {{name}} are the only "
                f"fields (write {{{{ and }}}} for a brace): {type(e).__name__} {e}",
            ) from None
    return [
        LogSource(u, n, tuple(fragments), reference_from, allow_truncated)
        for u, n in zip(urls, log_names(urls), strict=True)
    ]
