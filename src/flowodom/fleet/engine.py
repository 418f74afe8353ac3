"""What every fleet task does on its worker, whatever the command: the configuration built from
the log's meta and the user's fragments, the one call into the estimator, inputs read by path
or URL (fsspec), content hashes for resuming, and metrics flattened into one table row.

`config`/`derive` and `run` are the only places the fleet code constructs configurations or
calls the estimator, so an estimator API change is a change here alone.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..config import Config, build_config, parse_set, read_toml
from ..errors import ConfigError, InputError

if TYPE_CHECKING:
    from ..batch import RunResult
    from ..log import Log, ReferenceStream


@dataclass(frozen=True)
class Fragment:
    """A piece of configuration ({section: {key: value}}) and where it came from, for errors."""

    where: str
    body: Mapping[str, Mapping[str, Any]]


def user_fragments(files: Sequence[str | Path] = (), sets: Sequence[str] = ()) -> list[Fragment]:
    """`--config FILE` and `--set k=v` as fragments in precedence order. The files are read
    here, on the client: a worker on another machine need not see them."""
    out = [Fragment(str(f), read_toml(f)) for f in files]
    out += [Fragment(f"--set {s}", parse_set(s)) for s in sets]
    return out


def derive(cfg: Config, fragment: Fragment) -> Config:
    """A new configuration: `cfg` with `fragment` applied (validated); `cfg` is unchanged."""
    return cfg.replace(fragment.body, where=fragment.where)


def config(
    meta: Mapping[str, Any] | None,
    fragments: Iterable[Fragment] = (),
    meta_source: str = "meta.toml",
) -> Config:
    """Defaults < the log's meta < each fragment in order (--config files, --set, variants)."""
    cfg = build_config(meta, meta_source=meta_source)
    for f in fragments:
        cfg = derive(cfg, f)
    return cfg


@contextmanager
def quiet() -> Iterator[None]:
    """flowodom's warnings unissued: what a worker runs keeps them in its result (a row's
    `warnings`, a report's own list); issued, a worker would print them, with their source
    lines, into the terminal of whoever started it."""
    import warnings

    from ..errors import FlowodomWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        yield


def run(log: Log, cfg: Config) -> RunResult:
    """The estimator over a whole log (no progress bar: workers have no terminal)."""
    from ..batch import run as run_log

    with quiet():
        return run_log(log, cfg, progress=False)


EXACT_REFERENCE = Fragment(
    "exact reference (the simulator's truth)",
    {"reference": {"sigma_xy_m": 0.0, "sigma_z_m": 0.0, "sigma_yaw_deg": 0.0}},
)


# ---- inputs by path or URL ------------------------------------------------------------------


def path_name(text: str) -> str:
    """`text` as one path component of a results directory, however it was made (a log's
    name, a --grid value such as '../x'): '/', '\\' and NUL percent-encoded, and '', '.' and
    '..' spelled out, so nothing lands outside `-o` or on its parent. Deterministic, so a
    resumed batch finds its results."""
    out = text.replace("/", "%2F").replace("\\", "%5C").replace("\0", "%00")
    return {"": "%00", ".": "%2E", "..": "%2E%2E"}.get(out, out)


def is_url(source: str) -> bool:
    return "://" in source and not source.startswith("file://")


def local_path(source: str) -> Path:
    return Path(source.removeprefix("file://"))


@contextmanager
def fetched(source: str) -> Iterator[Path]:
    """A local path holding `source`: the path itself, or a temporary copy of a URL's file or
    directory (anything fsspec opens: s3://, gcs://, http://, ...), removed afterwards."""
    if not is_url(source):
        yield local_path(source)
        return
    import fsspec

    try:
        fs, path = fsspec.core.url_to_fs(source)
        tmp = Path(tempfile.mkdtemp(prefix="flowodom-"))
        target = tmp / path_name(path.rstrip("/").rpartition("/")[2] or "log")
        if fs.isdir(path):
            fs.get(path.rstrip("/") + "/", str(target), recursive=True)
        else:
            fs.get(path, str(target))
    except (OSError, ValueError, ImportError) as e:
        raise InputError(source, f"cannot fetch: {e}") from None
    try:
        yield target
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def content_hash(path: Path) -> str:
    """SHA-256 of a file's bytes, or of a directory's files (relative names and bytes, in name
    order): the same log gives the same hash wherever it lies."""
    if not path.exists():
        raise InputError(str(path), "no such file or directory")
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        h.update(str(f.relative_to(path) if path.is_dir() else f.name).encode() + b"\0")
        with f.open("rb") as fh:
            while chunk := fh.read(1 << 20):
                h.update(chunk)
    return str(h.hexdigest())


def calibrations_digest(
    fragments: Iterable[Fragment], meta: Mapping[str, Any] | None = None
) -> list[str]:
    """Content hashes of the calibrations a task may read: the files its log's `meta` and its
    fragments name (`[speed] calibration`, `[mag] calibration`), and the calibrations shipped
    with flowodom (a reader's meta may name one): a refitted curve is a new input, so its
    tasks run again. A
    named file that is not there (or not a file) is hashed by its name: the run says what is
    wrong with it, or the variant does not apply and never reads it."""
    from ..calibration import calibration_file
    from ..calibration.curves import BUILTIN, builtin_calibrations

    out = [content_hash(calibration_file(BUILTIN + n)) for n in builtin_calibrations()]
    cfg = config(meta, fragments)
    for named in (str(cfg["speed"]["calibration"]), str(cfg["mag"]["calibration"])):
        if named and not named.startswith(BUILTIN):
            path = calibration_file(named)
            out.append(content_hash(path) if path.is_file() else f"not a file: {named}")
    return out


def task_hash(*parts: Any) -> str:
    """A hash of JSON-able task inputs (content hashes, configuration, names)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def read_reference_source(source: str) -> ReferenceStream:
    """A reference from a path or URL: a log (its reference stream) or a reference file."""
    from ..evaluate import read_reference

    with fetched(source) as p:
        return read_reference(p)


# ---- one row per task -----------------------------------------------------------------------


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested metrics as one level: {'errors': {'east': {'rms_m': 1}}} -> {'errors.east.rms_m':
    1}; lists become `.0`, `.1`, ...; non-finite numbers become None; numbers are floats."""
    out: dict[str, Any] = {}
    items: Iterable[tuple[Any, Any]] = tree.items()
    for k, v in items:
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, name + "."))
        elif isinstance(v, list | tuple):
            out.update(flatten({str(i): x for i, x in enumerate(v)}, name + "."))
        elif isinstance(v, bool) or v is None or isinstance(v, str):
            out[name] = v
        elif isinstance(v, int | float):
            out[name] = float(v) if math.isfinite(v) else None
        else:
            out[name] = str(v)
    return out


def error_line(e: BaseException) -> str:
    """An exception as the one line the user sees (our errors already name the file)."""
    from ..errors import FlowodomError

    text = str(e).strip().splitlines()[0] if str(e).strip() else ""
    return text if isinstance(e, FlowodomError) else f"{type(e).__name__}: {text}"


def guarded(row: dict[str, Any], work: Callable[[], Mapping[str, Any]]) -> dict[str, Any]:
    """A worker's task: `row` updated with what `work()` returns, or with the one-line error
    of its failure (never raised: the other tasks go on), and the task's time (s)."""
    t0 = time.perf_counter()
    try:
        row.update(work())
    except Exception as e:  # every failure becomes the task's one-line error
        row["error"] = error_line(e)
    row["task_time_s"] = time.perf_counter() - t0
    return row


def check_fragments(fragments: Sequence[Fragment]) -> None:
    """Validate fragments against the schema on the client, before anything runs."""
    config(None, fragments)


def parse_grid(items: Sequence[str]) -> list[list[Fragment]]:
    """`--grid section.key=v1,v2,...` options as their cross product: one list of fragments
    per combination (a single empty list without any grid)."""
    combos: list[list[Fragment]] = [[]]
    for item in items:
        lhs, sep, rhs = item.partition("=")
        values = [v.strip() for v in rhs.split(",") if v.strip()]
        if not sep or not values:
            raise ConfigError(f"--grid {item!r}", "expected section.key=v1,v2,...")
        frags = [Fragment(f"--grid {lhs}={v}", parse_set(f"{lhs}={v}")) for v in values]
        combos = [[*c, f] for c in combos for f in frags]
    return combos


def fragment_label(f: Fragment) -> str:
    """'speed.scale=none' for a one-key fragment (grid values), else its `where`."""
    keys = [(s, k, v) for s, body in f.body.items() for k, v in body.items()]
    if len(keys) == 1:
        s, k, v = keys[0]
        return f"{s}.{k}={v}"
    return f.where


# ---- finished tasks on disk (resuming) -------------------------------------------------------

DONE = "task.json"
OUTPUTS = "outputs"  # task.json's record of the task's files: name -> content hash


def finished(directory: Path, key: str) -> dict[str, Any] | None:
    """The row a finished task left in `directory` when it was made from the same inputs
    (`key`) and every output it recorded is still there with the content it had, else None
    (a deleted or truncated traj.csv runs the task again). task.json is written last."""
    p = directory / DONE
    try:
        row = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if not (isinstance(row, dict) and row.get("hash") == key):
        return None
    recorded = row.pop(OUTPUTS, {})
    if not isinstance(recorded, dict):
        return None
    for name, digest in recorded.items():
        f = directory / path_name(str(name))
        try:
            if not f.is_file() or content_hash(f) != digest:
                return None
        except (OSError, InputError):
            return None
    return row


def mark_finished(directory: Path, row: Mapping[str, Any], outputs: Iterable[str] = ()) -> None:
    """Write task.json (atomically), after every other output of the task, with the content
    hash of each of `outputs` (file names in `directory`) for `finished` to check."""
    from ..atomic import write_atomic_text

    record = {**dict(row), OUTPUTS: {n: content_hash(directory / n) for n in outputs}}
    text = json.dumps(record, default=str)
    write_atomic_text(directory / DONE, lambda f: print(text, file=f, end=""))
