"""`batch`, `study` and `tune` on real Dask clusters: a `dask scheduler` with a `dask worker`
started as separate processes on 127.0.0.1, and a batch on its own LocalCluster killed part-way
and resumed."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from fleet_sim import ESTIMATOR, WHITE, write_logs
from flowodom import run
from flowodom.cli import main
from flowodom.config import build_config
from flowodom.evaluate import evaluate, read_reference
from flowodom.io import read_log
from flowodom.sim import simulate, write_sim


def sim_sets(overrides: dict[str, object]) -> list[str]:
    return [f"--set=sim.{k}={json.dumps(v)}" for k, v in overrides.items()]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """`dask scheduler` and one `dask worker` (one single-threaded process) started as
    separate processes on 127.0.0.1, by the scheduler's address; stopped afterwards."""
    from flowodom.estimator.odometry import preload

    preload()  # the worker loads numba's cache instead of compiling the kernel
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "dask"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [
        subprocess.Popen(
            [*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            **quiet,  # type: ignore[call-overload]
        )
    ]
    try:
        worker = [*dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1"]
        worker += ["--no-dashboard", "--death-timeout", "60"]
        procs.append(subprocess.Popen(worker, **quiet))  # type: ignore[call-overload]
        yield address
    finally:
        for p in procs:  # nothing of theirs needs a graceful close: the results are written
            p.kill()
            p.wait(timeout=20)


def test_batch_rows_match_a_direct_run_and_failures_count(tmp_path, cluster) -> None:
    logs = write_logs(tmp_path, range(2), 10.0)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "imu.csv").write_text("t,gx\nnot,a number\n")
    out = tmp_path / "out"
    args = ["batch", *logs, str(bad), "-o", str(out), "--scheduler", cluster, "--quiet"]
    args += [
        "--grid",
        "noise.gyro_density=1e-4,1e-3",
        "--reports",
        "1",
        *sum((["--set", s] for s in ESTIMATOR), []),
    ]
    assert main(args) == 2  # the bad log fails in both variants
    rows = pq.read_table(out / "metrics.parquet").to_pylist()
    assert len(rows) == 6
    assert {r["status"] for r in rows if r["log"] == "bad"} == {"failed"}
    assert all("bad" in r["error"] for r in rows if r["log"] == "bad")
    # The same numbers as `run` + `evaluate` in this process, against truth.csv.
    log = read_log(logs[0])
    cfg = build_config(log.meta, sets=[*ESTIMATOR, "noise.gyro_density=1e-3"])
    exact = build_config(
        log.meta,
        sets=[
            *ESTIMATOR,
            "noise.gyro_density=1e-3",
            "reference.sigma_xy_m=0",
            "reference.sigma_z_m=0",
            "reference.sigma_yaw_deg=0",
        ],
    )
    truth = read_reference(Path(logs[0]) / "truth.csv")
    m = evaluate(run(log, cfg).trajectory, truth, exact).result.to_json()
    row = next(r for r in rows if r["log"] == "log0" and r["variant"] == "noise.gyro_density=0.001")
    assert row["final_position_error_m"] == pytest.approx(m["final_position_error_m"], rel=1e-9)
    assert row["errors.nees.mean"] == pytest.approx(m["errors"]["nees"]["mean"], rel=1e-9)
    assert (out / "log0" / "noise.gyro_density=0.001" / "traj.csv").is_file()
    page = (out / "summary.html").read_text()
    assert "report.html" in page and "Not finished" in page
    assert len(list(out.glob("*/*/report.html"))) == 1


def test_a_killed_batch_resumes_with_only_the_missing_tasks(tmp_path, cluster) -> None:
    """Killed while on its own LocalCluster (a worker process per --workers), resumed on the
    cluster started by hand."""
    logs = write_logs(tmp_path, range(2), 10.0)
    slow = tmp_path / "slow"
    os.mkfifo(slow)  # reading it blocks until a writer comes: the task that sleeps
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "flowodom", "batch", *logs, str(slow), "-o", str(out)]
    cmd += ["--workers", "1", "--quiet", "--reports", "0"]
    proc = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        done = [out / f"log{i}" / "full" / "task.json" for i in range(2)]
        deadline = time.monotonic() + 120
        while not all(p.is_file() for p in done):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert not (out / "metrics.parquet").exists()  # killed before the table: none half-written
    slow.unlink()
    write_sim(simulate("moses-lake-night", 7, {**WHITE, "path.length_m": 10.0}), slow)
    assert (
        main(
            [
                "batch",
                *logs,
                str(slow),
                "-o",
                str(out),
                "--workers",
                "1",
                "--quiet",
                "--reports",
                "0",
            ]
        )
        == 0
    )
    rows = {r["log"]: r for r in pq.read_table(out / "metrics.parquet").to_pylist()}
    assert [rows[n]["resumed"] for n in ("log0", "log1", "slow")] == [True, True, False]
    assert all(r["status"] == "ok" for r in rows.values())


def test_study_nees_inside_its_bounds_and_above_with_halved_densities(tmp_path, cluster) -> None:
    honest = simulate("moses-lake-night", 0, {**WHITE, "path.length_m": 20.0}).info
    common = ["--seeds", "0-5", "--scheduler", cluster, "--quiet", "--step", "5"]
    common += sim_sets({**WHITE, "path.length_m": 20.0}) + [f"--set={s}" for s in ESTIMATOR]
    assert main(["study", "moses-lake-night", "-o", str(tmp_path / "ok"), *common]) == 0
    half = [
        f"--set=noise.speed_density={honest['speed_density'] / 2}",
        f"--set=noise.gyro_density={honest['gyro_density'] / 2}",
    ]
    assert main(["study", "moses-lake-night", "-o", str(tmp_path / "half"), *common, *half]) == 0
    ok = json.loads((tmp_path / "ok" / "study.json").read_text())["default"]
    bad = json.loads((tmp_path / "half" / "study.json").read_text())["default"]
    assert ok["runs"] == bad["runs"] == 6
    assert ok["verdict"] == "consistent" and ok["fraction_of_times"]["inside"] >= 0.9
    assert bad["verdict"] == "optimistic" and bad["fraction_of_times"]["above"] >= 0.9
    # Twice the error of what is predicted: about four times the average NEES.
    ratio = np.nanmean(np.array(bad["average_nees"][2:]) / np.array(ok["average_nees"][2:]))
    assert 2.5 < ratio < 5.5
    for name in ("study.html", "nees.png", "fig3-drift.png", "runs.parquet"):
        assert (tmp_path / "ok" / name).is_file()


def test_tune_recovers_the_densities_of_simulated_logs(tmp_path, cluster, capsys) -> None:
    logs = write_logs(tmp_path, range(6), 60.0)
    true = simulate("moses-lake-night", 0, WHITE).info
    out = tmp_path / "noise.toml"
    start = ["--set=noise.speed_density=0.02", "--set=noise.gyro_density=0.001"]
    args = ["tune", *logs, "-o", str(out), "--scheduler", cluster, "--quiet", *start]
    assert main(args + [f"--set={s}" for s in ESTIMATOR]) == 0
    fitted = tomllib.loads(out.read_text())["noise"]
    assert fitted["speed_density"] == pytest.approx(true["speed_density"], rel=0.15)
    assert fitted["gyro_density"] == pytest.approx(true["gyro_density"], rel=0.15)
    captured = capsys.readouterr()
    text = captured.out
    assert "mean NEES before" in text and "--config" in text
    assert "at each time" not in captured.err  # random walks: the joint fit stands


def test_tune_on_crazyflie_flights_says_why_a_flight_stays_outside(
    cluster, tmp_path, capsys
) -> None:
    data = os.environ.get("FLOWODOM_REAL_DATA")
    names = ("0425-traj1", "0425-traj11", "0425-traj9")
    flights = [Path(data or "-") / "crazyflie-flowdeck" / f for f in names]
    if not all(f.is_file() for f in flights):
        pytest.skip("FLOWODOM_REAL_DATA/crazyflie-flowdeck not available")
    out = tmp_path / "cf.toml"
    args = ["tune", *map(str, flights), "-o", str(out), "--scheduler", cluster, "--quiet"]
    assert main([*args, "--set", "motion.model=holonomic"]) == 0
    captured = capsys.readouterr()
    text = captured.out
    # A flight's errors grow and shrink with its path: no random walk, so the per-time fit.
    assert "fitted to the errors at each time" in captured.err
    for f in flights:
        (line,) = [x for x in text.splitlines() if x.startswith(f"{f.name} ")]
        if line.endswith("outside"):  # the after column: then the report says why
            (why,) = [x for x in text.splitlines() if x.startswith(f"{f.name}: outside")]
            # ... in words on the side its NEES is on (issue 29 item 7: they contradicted it).
            below = float(line.split()[-4]) < float(line.split()[-2].strip("[,"))
            pessimistic = "smaller than what no tuned key sets predicts" in why
            assert pessimistic == below or "the logs disagree" in why, (line, why)
    fitted = tomllib.loads(out.read_text())["noise"]
    assert fitted["speed_density"] > 0 and fitted["gyro_density"] > 0


def test_local_workers_keep_glibc_s_trim_threshold_and_format_on_one_thread() -> None:
    """Dask's MALLOC_TRIM_THRESHOLD_ made every task ~45 % slower; OMP_NUM_THREADS=1 (Dask's)
    is also flowodom's thread count, so a one-thread worker formats CSV on one thread."""
    from flowodom.fleet import cluster
    from flowodom.io.tables import threads

    def environ() -> tuple[str | None, str | None, int]:
        return (
            os.environ.get("MALLOC_TRIM_THRESHOLD_"),
            os.environ.get("OMP_NUM_THREADS"),
            threads(),
        )

    with cluster.connect(None, 1) as client:
        (got,) = client.run(environ).values()
    assert got == (None, "1", 1)


def test_a_local_worker_gets_its_memory_and_only_connect_s_own_are_released() -> None:
    """One local worker gets all the memory, as n_workers=1 gives (a cluster started with no
    worker gives each one core's share), and release_workers scales down the cluster
    `connect` started, never a caller's own."""
    from distributed import Client, LocalCluster
    from distributed.system import MEMORY_LIMIT

    from flowodom.fleet import cluster

    with cluster.connect(None, 1) as client:
        limits = [w["memory_limit"] for w in client.scheduler_info()["workers"].values()]
        assert limits == [pytest.approx(MEMORY_LIMIT, rel=0.01)]
        cluster.release_workers(client)
        deadline = time.monotonic() + 30
        while client.scheduler_info()["workers"] and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not client.scheduler_info()["workers"]
    with (
        LocalCluster(n_workers=1, processes=False, dashboard_address="127.0.0.1:0") as own,
        Client(own) as mine,
    ):
        cluster.release_workers(mine)
        assert mine.submit(lambda: 1).result(timeout=30) == 1


def test_threads_follow_omp_num_threads(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from flowodom.io.tables import threads

    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert threads() == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "junk")
    assert threads() == len(os.sched_getaffinity(0))


def test_a_batch_with_reports_prints_no_python_warnings(tmp_path) -> None:
    """A report's run warns (no calibration for some flow samples); the worker keeps that in
    the report and prints nothing in the user's terminal."""
    from flowodom.sim import simulate, write_sim

    log = tmp_path / "log"
    write_sim(simulate("drift-2h", 1, {"imu.grade": "mems", "duration_s": 120.0}), log)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "flowodom", "batch", str(log), "-o", str(out), "--quiet"]
    done = subprocess.run(
        [*cmd, "--workers", "1", "--reports", "1"], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert (out / "log" / "full" / "report.html").is_file()
    assert "Warning" not in done.stderr, done.stderr  # neither flowodom's nor Dask's port one


_RUNNING = {"now": 0, "most": 0}
_LOCK = threading.Lock()


def _sleep(s: float) -> float:
    """Sleeps s; `_RUNNING` counts how many run at once (in-process workers)."""
    with _LOCK:
        _RUNNING["now"] += 1
        _RUNNING["most"] = max(_RUNNING["most"], _RUNNING["now"])
    time.sleep(s)
    with _LOCK:
        _RUNNING["now"] -= 1
    return s


@pytest.mark.parametrize("threads", [1, 2])
def test_on_idle_comes_once_when_a_worker_thread_has_nothing_left(threads: int) -> None:
    """With 2 threads it comes while the long last task still runs (the client's next work
    takes the idle core); with 1 thread only after the last task."""
    from distributed import Client, LocalCluster

    from flowodom.fleet import cluster

    durations = [0.05] * 5 + [1.5]
    done: list[float] = []
    seen: list[int] = []
    with (
        LocalCluster(
            n_workers=1,
            threads_per_worker=threads,
            processes=False,
            dashboard_address="127.0.0.1:0",
        ) as local,
        Client(local) as client,
    ):
        failed = cluster.execute(
            client,
            iter(durations),
            _sleep,
            lambda _t, r: bool(done.append(r)),  # type: ignore[func-returns-value]
            len(durations),
            progress=False,
            on_idle=lambda: seen.append(len(done)),
        )
    assert failed == 0 and sorted(done) == sorted(durations)
    assert seen == ([len(durations) - 1] if threads == 2 else [len(durations)])


def test_a_local_cluster_samples_its_diagnostics_coarser_unless_configured() -> None:
    """The scheduler times its event loop every 1 s and workers sample their stacks every
    100 ms instead of Dask's 20 ms and 10 ms; a value the user configured is kept."""
    import dask

    from flowodom.fleet import cluster

    tick, profile = cluster.DIAGNOSTICS

    def seen(client) -> tuple[str, str]:  # type: ignore[no-untyped-def]
        on_scheduler = client.run_on_scheduler(lambda: dask.config.get(tick))
        on_workers = set(client.run(lambda: dask.config.get(profile)).values())
        assert len(on_workers) == 1
        return on_scheduler, on_workers.pop()

    with cluster.connect(None, 1) as client:
        assert seen(client) == ("1s", "100ms")
    with dask.config.set({profile: "50ms"}), cluster.connect(None, 1) as client:
        assert seen(client) == ("1s", "50ms")


def test_execute_queues_for_the_workers_that_join_while_it_runs() -> None:
    """A cluster with one worker thread at the start, six soon after: six tasks then run at
    once (queued for one thread, at most four would)."""
    from distributed import Client, LocalCluster

    from flowodom.fleet import cluster

    _RUNNING.update(now=0, most=0)
    durations = [0.3] * 40
    with (
        LocalCluster(
            n_workers=1, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0"
        ) as local,
        Client(local) as client,
    ):

        def done(_t: float, _r: object) -> bool:
            if len(local.workers) == 1:
                local.scale(6)
                # On a loaded machine the workers take seconds to join: the window under test
                # is the one execute sees after they have, not how fast they start.
                client.wait_for_workers(6, timeout=120)
            return False

        cluster.execute(client, iter(durations), _sleep, done, len(durations), False)
    assert _RUNNING["most"] == 6


def test_progress_is_plain_lines_where_stderr_is_no_terminal(capsys) -> None:  # type: ignore[no-untyped-def]
    """A CI log or a pipe gets lines (the last with the totals), never a bar's carriage
    returns; at most one line per interval before the last."""
    from distributed import Client, LocalCluster

    from flowodom.fleet import cluster

    with (
        LocalCluster(
            n_workers=1, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0"
        ) as local,
        Client(local) as client,
    ):
        durations = [0.01] * 5
        cluster.execute(client, iter(durations), _sleep, lambda _t, r: r > 1, 5, desc="batch")
    err = capsys.readouterr().err
    assert "\r" not in err
    assert err.strip().splitlines()[-1].startswith("flowodom: batch: 5/5 tasks, 0 failed, ")
    lines = cluster.ProgressLines(3, "study", every_s=0.0)
    for done in (1, 2, 3):
        lines.show(done, failed=done - 1)
    shown = capsys.readouterr().err.splitlines()
    assert [line.split(", ")[0:2] for line in shown] == [
        ["flowodom: study: 1/3 tasks", "0 failed"],
        ["flowodom: study: 2/3 tasks", "1 failed"],
        ["flowodom: study: 3/3 tasks", "2 failed"],
    ]
    assert "s left" in shown[0] and "s left" not in shown[-1]
    # The first line at once (the phase has begun), then none within the interval, the last.
    quiet = cluster.ProgressLines(3, "tune", every_s=3600.0)
    for done in (0, 1, 2, 3):
        quiet.show(done, failed=0)
    shown = capsys.readouterr().err.splitlines()
    assert [line.split(", ")[0] for line in shown] == [
        "flowodom: tune: 0/3 tasks",
        "flowodom: tune: 3/3 tasks",
    ]


class _FakeQueue:
    """An `as_completed` whose futures complete at given times of a fake clock, which its
    condition's wait advances (by the timeout: nothing wakes it earlier)."""

    def __init__(self, times: list[float]) -> None:
        self.now = 0.0
        self.times = sorted(times)
        self.thread_condition = self

    def __enter__(self) -> None:
        pass

    def __exit__(self, *_: object) -> None:
        pass

    def wait(self, timeout: float) -> None:
        self.now += timeout

    def is_empty(self) -> bool:
        return not self.times

    def has_ready(self) -> bool:
        return bool(self.times) and self.times[0] <= self.now

    def __next__(self) -> float:
        return self.times.pop(0)


def test_progress_lines_come_every_ten_seconds_while_no_task_finishes(capsys) -> None:  # type: ignore[no-untyped-def]
    """Tasks finishing at 3, 25 and 37 s: a line at 0 s, then every 10 s between them (they
    came only with a finished task: 3 s and 25 s, 22 s apart), and the last at 37 s."""
    from flowodom.fleet import cluster

    queue = _FakeQueue([3.0, 25.0, 37.0])
    lines = cluster.ProgressLines(3, "batch", clock=lambda: queue.now)
    done = 0
    at: list[float] = []

    def tick() -> None:
        before = lines.last
        lines.show(done, 0)
        if lines.last != before:
            at.append(queue.now)

    for _ in cluster.as_they_come(queue, tick, wait_s=cluster.WAIT_S):
        done += 1
    lines.show(done, 0)
    at.append(queue.now)
    assert np.diff(at[:-1]) == pytest.approx([10.0] * 3, abs=cluster.WAIT_S + 1e-9)
    assert at[0] == 0.0 and at[-1] == pytest.approx(37.0, abs=cluster.WAIT_S + 1e-9)
    shown = [line.split(", ")[0] for line in capsys.readouterr().err.splitlines()]
    assert shown == [f"flowodom: batch: {n}/3 tasks" for n in (0, 1, 1, 2, 3)]


@pytest.mark.parametrize("tty", [False, True])
def test_execute_shows_progress_while_its_one_task_runs(monkeypatch, tty: bool) -> None:  # type: ignore[no-untyped-def]
    """On a real cluster, a task that finishes only once the progress has been shown twice
    since it began (not by a time: it must be shown while the task runs): in a pipe two
    lines, on a terminal two redraws of the bar (each second: its elapsed time goes on)."""
    from distributed import Client, LocalCluster

    from flowodom.fleet import cluster

    shown_at = "batch: 0/1 tasks" if not tty else "batch:   0%"
    needed = 2 if not tty else 3  # the bar is drawn once as it opens

    class Stderr:
        def __init__(self) -> None:
            self.text = ""

        def isatty(self) -> bool:
            return tty

        def write(self, s: str) -> int:
            self.text += s
            if self.text.count(shown_at) >= needed:
                _SEEN.set()
            return len(s)

        def flush(self) -> None:
            pass

    err = Stderr()
    monkeypatch.setattr(sys, "stderr", err)
    _SEEN.clear()
    with (
        LocalCluster(
            n_workers=1, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0"
        ) as local,
        Client(local) as client,
    ):
        lines = cluster.ProgressLines(1, "batch", every_s=0.0)
        cluster.execute(
            client, [60.0], _until_seen, lambda _t, r: not r, 1, desc="batch", lines=lines
        )
    assert err.text.count(shown_at) >= needed
    if tty:
        assert "1/1 [" in err.text and "flowodom: batch" not in err.text
    else:
        shown = [line.split(", ")[0] for line in err.text.splitlines()]
        assert shown[-1] == "flowodom: batch: 1/1 tasks"


_SEEN = threading.Event()


def _until_seen(timeout_s: float) -> bool:
    """True once the test has seen its lines (an in-process worker shares the event)."""
    return _SEEN.wait(timeout_s)
