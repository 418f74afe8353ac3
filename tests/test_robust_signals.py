"""Signals while a command writes (docs/robustness.md, "Signals"): SIGTERM, which `timeout`,
systemd and batch schedulers send, ends a command as Ctrl-C does (exit 143, one line, no
half-written output and no temporary file left), and the temporary files of a process that
was killed outright (kill -9) are removed by the next write of the same output."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from cli_checks import logdir
from flowodom import atomic
from flowodom.cli import main
from flowodom.io import read_trajectory, write_log_dir
from synth import planar_log

__all__ = ["logdir"]  # the fixture

HOST = socket.gethostname().replace("/", "_")
TIMEOUT_S = 120.0


def _temporaries(d: Path) -> list[str]:
    return sorted(n for n in os.listdir(d) if n.startswith("."))


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


needs_handlers = pytest.mark.skipif(
    threading.current_thread() is not threading.main_thread()
    or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL,
    reason="SIGTERM is handled only from the main thread, over the default handler",
)


@needs_handlers
@pytest.mark.parametrize("output", ["traj.csv", "traj.parquet", "traj.tum"])
def test_sigterm_while_writing_leaves_nothing(logdir, tmp_path, capsys, monkeypatch, output):
    out = tmp_path / "out" / output
    real = os.replace

    def terminated_at_rename(src, dst):
        # The signal comes when the temporary file is written whole but not yet in place.
        if Path(dst) == out.resolve():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5.0)  # the handler raises at once: never reached
        return real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", terminated_at_rename)
    capsys.readouterr()
    code = main(["run", str(logdir), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 128 + signal.SIGTERM, err
    assert err.splitlines()[-1] == "flowodom: terminated" and "Traceback" not in err
    assert not (tmp_path / "out").exists()  # the directory it made is gone too
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the caller's handler back


def test_a_killed_writers_temporaries_are_removed_by_the_next_write(logdir, tmp_path):
    out = tmp_path / "traj.csv"
    dead, alive = _dead_pid(), os.getppid()
    stale = [f".traj.csv.{HOST}.{dead}.abcd1234.tmp", f".traj.csv.{HOST}.{dead}.ab_cd123"]
    kept = [
        f".traj.csv.{HOST}.{alive}.abcd1234.tmp",  # a running writer's
        f".traj.csv.otherhost.{dead}.abcd1234.tmp",  # another host's: its PIDs are not ours
        f".other.csv.{HOST}.{dead}.abcd1234.tmp",  # another output's
        ".traj.csv.notes",  # no temporary file's name
    ]
    for name in stale[:1] + kept:
        (tmp_path / name).write_text("x")
    (tmp_path / stale[1]).mkdir()  # a bag writer's temporary directory
    (tmp_path / stale[1] / "bag").write_text("x")
    assert main(["run", str(logdir), "-o", str(out)]) == 0
    assert _temporaries(tmp_path) == sorted(kept)
    assert len(read_trajectory(out)) > 0


@pytest.fixture(scope="module")
def long_log(tmp_path_factory) -> Path:
    # Long enough that the run, written as it goes, is still writing when it is signalled.
    d = tmp_path_factory.mktemp("long") / "log"
    write_log_dir(planar_log(duration=900.0, speed=0.3, yaw_rate=0.02), d)
    return d


def _signalled_run(log: Path, out: Path, sig: int) -> tuple[int, str]:
    """`flowodom run LOG -o OUT` in a process of its own, sent `sig` once its temporary file
    is there (it is writing); its exit status and stderr."""
    cmd = [sys.executable, "-m", "flowodom", "run", str(log), "-o", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while not any(n.endswith(".tmp") for n in _temporaries(out.parent)):
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"the run never wrote: {proc.communicate()[1]}")
            time.sleep(0.002)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


def test_sigterm_ends_a_run_whole_and_kill_9_is_cleaned_up(long_log, tmp_path):
    out = tmp_path / "traj.csv"
    code, err = _signalled_run(long_log, out, signal.SIGTERM)
    assert code == 128 + signal.SIGTERM, err
    assert err.splitlines()[-1] == "flowodom: terminated" and "Traceback" not in err
    assert _temporaries(tmp_path) == [] and not out.exists()
    # kill -9 cannot be handled: its temporary file stays, until the next run of that output.
    code, _ = _signalled_run(long_log, out, signal.SIGKILL)
    assert code == -signal.SIGKILL and len(_temporaries(tmp_path)) == 1
    assert main(["run", str(long_log), "-o", str(out)]) == 0
    assert _temporaries(tmp_path) == [] and read_trajectory(out).t[-1] > 899.0


def test_a_sigterm_inside_a_finalizer_is_delivered_again_after_it(monkeypatch):
    """Python ignores what a `__del__` raises: a SIGTERM landing in one (llvmlite frees its
    objects while the estimator loads) let a run go on to its end with exit 0. There the
    handler sends the signal again a moment later; anywhere else it raises at once."""
    from flowodom.cli import REDELIVER_S, Terminated, _raise_terminated

    sent: list[tuple[int, int]] = []
    monkeypatch.setattr(os, "kill", lambda pid, sig: sent.append((pid, sig)))
    raised: list[BaseException] = []

    class Finalized:
        def __del__(self) -> None:
            try:
                _raise_terminated(signal.SIGTERM, sys._getframe())
            except BaseException as e:  # what Python would have swallowed
                raised.append(e)

    Finalized()  # freed at once: its __del__ runs here
    deadline = time.monotonic() + 20 * REDELIVER_S
    while not sent and time.monotonic() < deadline:
        time.sleep(REDELIVER_S / 5)
    assert raised == [] and sent == [(os.getpid(), signal.SIGTERM)]
    with pytest.raises(Terminated):
        _raise_terminated(signal.SIGTERM, sys._getframe())


def test_a_ctrl_c_while_the_command_loads_is_one_line(monkeypatch, capsys):
    # Building the parser imports the command's modules (a second of numpy and scipy): a
    # Ctrl-C then was a KeyboardInterrupt traceback, exit -2.
    import flowodom.cli as cli

    def interrupted(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "build_parser", interrupted)
    assert main(["run", "nothing", "-o", "x.csv"]) == 130
    assert capsys.readouterr().err == "flowodom: interrupted\n"
