"""`flowodom study`: a Monte Carlo of the simulator, one Dask task per (seed, variant).

Each task simulates its seed on the worker, runs the estimator and evaluates it against the
exact truth; it sends back one row of metrics and the small series `consistency.sample` makes.
The client folds the series into a `consistency.Accumulator` per variant as they arrive and
keeps only the rows, so memory grows with the rows alone. Settings named `sim.NAME` (in `--set`
and `--grid`) are simulator parameters; the others are estimator configuration keys.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError, InputError
from . import engine, report_study
from .consistency import Accumulator
from .engine import Fragment

if TYPE_CHECKING:
    from distributed import Client

FORMAT = 1
# What a study writes in its directory (and each run's record in tasks/).
ROWS = "runs.parquet"
WRITES = (ROWS, *report_study.WRITES)
SIM = "sim"  # the pseudo-section of simulator parameters in --set and --grid


MAX_SEEDS = 100_000


def parse_seeds(text: str) -> list[int]:
    """'0-499', '3', '0-9,20-29' -> the seeds in order, each once; at most MAX_SEEDS (a
    study of more would not finish, and its list alone can exhaust memory)."""
    seeds: dict[int, None] = {}
    for part in text.split(","):
        a, sep, b = part.strip().partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            raise ConfigError(f"--seeds {text!r}", "expected e.g. 0-499 or 0,3,7-9") from None
        if lo < 0 or hi < lo:
            raise ConfigError(f"--seeds {text!r}", f"{part!r} is not a range of seeds >= 0")
        if hi - lo + 1 + len(seeds) > MAX_SEEDS:
            raise ConfigError(f"--seeds {text[:60]!r}", f"more than {MAX_SEEDS} seeds")
        seeds.update(dict.fromkeys(range(lo, hi + 1)))
    return list(seeds)


def split(fragments: Sequence[Fragment]) -> tuple[dict[str, Any], list[Fragment]]:
    """Simulator overrides (the `sim` section, dotted names) and the estimator fragments."""
    sim: dict[str, Any] = {}
    est = []
    for f in fragments:
        if SIM in f.body:
            sim.update(f.body[SIM])
        rest = {s: b for s, b in f.body.items() if s != SIM}
        if rest:
            est.append(Fragment(f.where, rest))
    return sim, est


@dataclass(frozen=True)
class StudyTask:
    preset: str
    seed: int
    variant: str  # name of the --grid combination ('default' without one)
    fragments: tuple[Fragment, ...]  # --set then this combination's --grid values
    step_s: float  # grid of the consistency series (s)
    out: str

    @property
    def directory(self) -> Path:
        return Path(self.out) / "tasks" / self.variant / f"seed-{self.seed:05d}"


def plan(
    preset: str,
    seeds: Sequence[int],
    out: str | Path,
    fragments: Sequence[Fragment] = (),
    grid: Sequence[str] = (),
    step_s: float = 10.0,
) -> list[StudyTask]:
    """Every task of a study, checked first: preset, simulator parameters and estimator keys."""
    from ..sim.params import PRESETS, resolve

    if preset not in PRESETS:
        raise ConfigError(repr(preset), f"unknown preset (known: {', '.join(PRESETS)})")
    if PRESETS[preset][1].get("kind") == "calibration":
        raise ConfigError(f"preset {preset!r}", "makes several logs per seed: study needs a drive")
    if not seeds:
        raise ConfigError("--seeds", "no seed given")
    if not step_s > 0.0:
        raise ConfigError(f"--step {step_s!r}", "must be > 0")
    out_p = Path(out)
    if out_p.exists() and not out_p.is_dir():
        raise InputError(str(out_p), "exists and is not a directory")
    combos = engine.parse_grid(grid)
    for c in combos:
        sim, est = split([*fragments, *c])
        resolve(preset, sim, "--set sim.*")
        engine.check_fragments(est)
    names = [
        engine.path_name("+".join(engine.fragment_label(f) for f in c) or "default") for c in combos
    ]
    return [
        StudyTask(preset, s, name, (*fragments, *c), step_s, str(out_p))
        for name, c in zip(names, combos, strict=True)
        for s in seeds
    ]


def run_task(task: StudyTask) -> dict[str, Any]:
    """One seed on a worker: its row (with `series` for the accumulator). Never raises."""
    row: dict[str, Any] = {"variant": task.variant, "seed": task.seed, "status": "failed"}
    return engine.guarded(row, lambda: _run_task(task))


def _run_task(task: StudyTask) -> dict[str, Any]:
    from ..evaluate import evaluate
    from ..log import ReferenceStream
    from ..sim import simulate
    from .consistency import sample

    sim_over, est = split(task.fragments)
    key = engine.task_hash(
        FORMAT,
        task.preset,
        task.seed,
        sim_over,
        [f.body for f in est],
        task.step_s,
        engine.calibrations_digest(est),
    )
    done = engine.finished(task.directory, key)
    if done is not None:
        return {**done, "resumed": True}
    s = simulate(task.preset, task.seed, sim_over)
    cfg = engine.config(s.log.meta, est, meta_source=f"simulated {task.preset} meta")
    t0 = time.perf_counter()
    result = engine.run(s.log, cfg)
    run_time = time.perf_counter() - t0
    truth = s.truth
    every = max(1, round(s.params["imu"]["rate_hz"] / s.params["truth"]["rate_hz"]))
    ref = ReferenceStream(truth.t[::every], truth.position[::every], truth.quat[::every])
    ev = evaluate(result.trajectory, ref, engine.derive(cfg, engine.EXACT_REFERENCE))
    out = {
        "hash": key,
        "status": "ok",
        "resumed": False,
        "run_time_s": run_time,
        "distance_m": s.info["distance_m"],
        "true_speed_density": s.info["speed_density"],
        "true_gyro_density": s.info["gyro_density"],
        "speed_density": cfg["noise"]["speed_density"],
        "gyro_density": cfg["noise"]["gyro_density"],
        **engine.flatten(ev.result.to_json()),
        "series": sample(ev, task.step_s),
    }
    engine.mark_finished(task.directory, out)
    return out


RATES = {
    "distance_m_per_sqrt_h": "drift.distance_m_per_sqrt_h",
    "heading_deg_per_sqrt_h": "drift.heading_deg_per_sqrt_h",
}


@dataclass(frozen=True)
class StudyResult:
    rows: list[dict[str, Any]]  # one per run, without the series
    consistency: dict[str, dict[str, Any]]  # per variant: `consistency.summarise`
    failed: int
    files: list[Path]


def study(
    tasks: Sequence[StudyTask],
    client: Client,
    progress: bool = True,
    on_note: Callable[[str], None] | None = None,
) -> StudyResult:
    """Run every task; write runs.parquet, study.json, the figures and study.html."""
    from . import cluster, summary

    note = on_note or (lambda _m: None)
    acc: dict[str, Accumulator] = {}
    rows: list[dict[str, Any]] = []

    def done(task: StudyTask, result: dict[str, Any] | BaseException) -> bool:
        if isinstance(result, BaseException):
            error = f"worker lost: {engine.error_line(result)}"
            result = {"variant": task.variant, "seed": task.seed, "status": "failed"}
            result["error"] = error
        series = result.pop("series", None)
        if series is not None:
            rates = {k: result.get(col) for k, col in RATES.items()}
            acc.setdefault(task.variant, Accumulator(task.step_s)).add(series, rates)
        rows.append(result)
        return result["status"] != "ok"

    failed = cluster.execute(
        client,
        iter(tasks),
        run_task,
        done,
        len(tasks),
        progress,
        "study",
        on_idle=summary.prefetch_plotting,
    )
    cluster.release_workers(client)
    resumed = sum(1 for r in rows if r.get("resumed"))
    if resumed:
        note(f"{resumed} of {len(tasks)} runs already done with the same inputs: not run again")
    rows.sort(key=lambda r: (r["variant"], r["seed"]))
    out = Path(tasks[0].out)
    note(f"writing {ROWS}, the consistency figures and the study's page")
    results = {v: a.result() for v, a in acc.items()}
    files = [summary.write_rows(rows, out / ROWS)]
    files += report_study.write(results, rows, out, tasks[0].preset)
    return StudyResult(rows, results, failed, files)
