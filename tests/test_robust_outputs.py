"""Issue 14, outputs: a path that cannot be written whole, or that names an input or another
output, is refused in one line before any work; devices and pipes are never replaced; a failed
write leaves nothing behind (docs/robustness.md)."""

from __future__ import annotations

import errno
import os
import shutil
import stat

import pytest

from cli_checks import digests, fails, logdir
from flowodom.atomic import atomic_path, write_atomic_text
from flowodom.cli import main
from flowodom.errors import OutputError
from flowodom.io import read_log, read_trajectory

__all__ = ["logdir"]  # the fixture


@pytest.mark.parametrize(
    ("output", "expect"),
    [
        ("", "'': empty output path"),
        ("-", "-: writing to standard output is not supported"),
        ("DIR", "is a directory (give a file name)"),
        ("/proc/version", "/proc/version: cannot write: "),
        ("/proc/flowodom/o.csv", "/proc/flowodom/o.csv: cannot write: "),
        ("FILE/o.csv", "cannot write: Not a directory"),
    ],
)
def test_unwritable_output_paths(logdir, tmp_path, capsys, output, expect) -> None:
    (tmp_path / "DIR").mkdir()
    (tmp_path / "FILE").write_text("x")
    path = str(tmp_path / output) if output in ("DIR", "FILE/o.csv") else output
    before = digests(tmp_path)
    err = fails(capsys, "run", logdir, "-o", path)
    assert expect in err
    assert digests(tmp_path) == before and sorted(os.listdir(tmp_path / "DIR")) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_directory_without_write_permission(logdir, tmp_path, capsys) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    err = fails(capsys, "run", logdir, "-o", ro / "o.csv")
    assert "ro/o.csv: cannot write: Permission denied" in err


def test_permission_denied_while_writing(logdir, tmp_path, capsys, monkeypatch) -> None:
    import tempfile

    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    err = fails(capsys, "run", logdir, "-o", tmp_path / "o.csv")
    assert "o.csv: cannot write: Permission denied" in err


def test_full_disk_leaves_no_partial_file(logdir, tmp_path, capsys, monkeypatch) -> None:
    from flowodom.io import tables

    real = tables._csv_parts

    def full(*args, **kwargs):
        parts = real(*args, **kwargs)
        yield next(parts)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(tables, "_csv_parts", full)
    out = tmp_path / "out"
    err = fails(capsys, "run", logdir, "-o", out / "traj.csv")
    assert "traj.csv: cannot write: No space left on device" in err
    assert not out.exists()  # neither the file nor its temporary, nor the directory made for it


def test_output_error_is_an_os_error_for_callers_that_shrug_off_a_failed_write(tmp_path) -> None:
    with pytest.raises(OSError, match="is a directory"), atomic_path(tmp_path):
        pass


# ---- 2. no output overwrites an input, a device or a pipe ---------------------------------------


def test_output_onto_an_input_is_refused(logdir, tmp_path, capsys) -> None:
    before = digests(logdir)
    link = tmp_path / "link.csv"
    link.symlink_to(logdir / "imu.csv")
    hard = tmp_path / "hard.csv"
    os.link(logdir / "flow.csv", hard)
    cases = [
        (["-o", logdir / "imu.csv"], "-o would overwrite an input"),
        (["-o", link], f"-o would overwrite an input ({logdir / 'imu.csv'})"),
        (["-o", hard], "-o would overwrite an input"),
        (["-o", tmp_path / "o.csv", "--windows", logdir / "flow.csv"], "--windows would overwrite"),
        (["-o", tmp_path / "o.csv", "--windows", tmp_path / "o.csv"], "named by both -o and"),
        (["-o", logdir / "meta.toml"], "-o would overwrite an input"),
        (["-o", logdir / "wheels.csv"], "-o would overwrite an input"),  # read next time
        (["-o", logdir, "--format", "ros2"], "-o would replace a directory holding an input"),
    ]
    for args, expect in cases:
        assert expect in fails(capsys, "run", logdir, *args)
    assert digests(logdir) == before and link.is_symlink()
    assert not (tmp_path / "o.csv").exists()


def test_an_output_beside_the_inputs_is_fine_and_can_be_replaced(logdir, capsys) -> None:
    for _ in range(2):
        assert main(["run", str(logdir), "-o", str(logdir / "traj.csv")]) == 0
    assert len(read_trajectory(logdir / "traj.csv")) == len(read_log(logdir).flow.t)


def test_writing_through_a_symlink_keeps_the_link(logdir, tmp_path, capsys) -> None:
    target = tmp_path / "real.csv"
    target.write_text("old\n")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    assert main(["run", str(logdir), "-o", str(link)]) == 0
    assert link.is_symlink() and len(read_trajectory(target)) > 0


def test_every_writing_command_refuses_to_overwrite_an_input(logdir, tmp_path, capsys) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[site]\nlatitude_deg = 47.1\n")
    traj = tmp_path / "traj.csv"
    assert main(["run", str(logdir), "-o", str(traj)]) == 0
    (logdir / "reference.csv").write_text("t,x,y,z\n0,0,0,0\n3,1,0,0\n")
    (logdir / "compare.json").write_text("")  # an (empty) TOML file given as --config
    demo = tmp_path / "demo"
    demo.mkdir()
    (demo / "meta.toml").write_text("")
    cases = [
        ["convert", logdir / "imu.csv", "-o", logdir],
        ["calibrate", "manual", logdir, "-o", cfg, "--config", cfg],
        ["calibrate", "manual", logdir, "-o", logdir / "flow.csv"],
        ["calibrate", "batch", logdir, "-o", tmp_path / "cal.toml", "--plot", logdir / "imu.csv"],
        ["calibrate", "batch", logdir, "-o", tmp_path / "c.png", "--windows", cfg, "--config", cfg],
        [
            "evaluate",
            traj,
            "--reference",
            logdir,
            "-o",
            logdir,
            "--config",
            logdir / "metrics.json",
        ],
        ["compare", logdir, "-o", logdir, "--config", logdir / "compare.json"],
        ["report", logdir, "-o", logdir / "reference.csv"],
        ["run", logdir, "-o", traj, "--set", f"speed.calibration='{traj}'"],
        ["run", logdir, "-o", traj, "--set", f"mag.calibration='{traj}'"],
        ["demo", "-o", demo, "--config", demo / "meta.toml"],
    ]
    (logdir / "metrics.json").write_text("")
    before = {d: digests(d) for d in (logdir, tmp_path, demo)}
    for argv in cases:
        assert "would overwrite an input" in fails(capsys, *argv), argv
    assert before == {d: digests(d) for d in (logdir, tmp_path, demo)}


def test_simulate_refuses_a_device_or_a_file_as_its_directory(tmp_path, capsys) -> None:
    f = tmp_path / "f"
    f.write_text("x")
    assert "exists and is not a directory" in fails(capsys, "simulate", "drift-2h", "-o", f)
    fifo = tmp_path / "p"
    os.mkfifo(fifo)
    assert "exists and is not a directory" in fails(capsys, "simulate", "drift-2h", "-o", fifo)


def test_a_named_pipe_is_refused_without_blocking(logdir, tmp_path, capsys) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    err = fails(capsys, "run", logdir, "-o", fifo)
    assert "is a named pipe, not a regular file" in err
    assert stat.S_ISFIFO(fifo.lstat().st_mode)


@pytest.mark.skipif(os.geteuid() != 0, reason="making a device node needs root")
def test_a_device_node_is_never_replaced(logdir, tmp_path, capsys) -> None:
    dev = tmp_path / "null"
    os.mknod(dev, 0o666 | stat.S_IFCHR, os.makedev(1, 3))  # a second /dev/null
    err = fails(capsys, "run", logdir, "-o", dev)
    assert "null: is a character device, not a regular file" in err
    with pytest.raises(OutputError, match="character device"):
        write_atomic_text(dev, lambda f: f.write("x"))
    assert stat.S_ISCHR(dev.lstat().st_mode) and dev.lstat().st_rdev == os.makedev(1, 3)


def test_convert_refuses_its_input_inside_the_output(tmp_path, capsys) -> None:
    from test_io_ulog import make_ulog

    d = tmp_path / "d"
    d.mkdir()
    src = make_ulog(tmp_path / "f.ulg")
    shutil.copy(src, d / "imu.csv")  # a ULog under an odd name
    assert "would overwrite an input" in fails(capsys, "convert", d / "imu.csv", "-o", d)
    assert (d / "imu.csv").read_bytes() == src.read_bytes()


def test_fleet_commands_refuse_an_output_that_is_an_input(logdir, tmp_path, capsys) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("")
    results = tmp_path / "results"
    results.mkdir()
    (results / "summary.html").write_text("")  # an (empty) TOML file given as --config
    (results / "study.json").write_text("")
    cases = [
        (["tune", logdir, "-o", logdir / "imu.csv"], "-o would overwrite an input"),
        (["tune", logdir, "-o", logdir / "wheels.csv"], "-o would overwrite an input"),
        (["tune", logdir, "-o", cfg, "--config", cfg], "-o would overwrite an input"),
        (["tune", logdir, "-o", results], "is a directory (give a file name)"),
        (["batch", logdir, "-o", logdir], "-o is an input"),
        # Results inside a log directory, or a log's results landing in it.
        (["batch", logdir, "-o", logdir / "res"], "inside the input"),
        (["batch", logdir, "-o", tmp_path], "-o would write log/full/traj.csv inside the input"),
        (["batch", logdir, "-o", results, "--config", results / "summary.html"], "overwrite"),
        # The task's trajectory goes to DIR/<log>/<variant>/traj.csv.
        (
            ["batch", logdir, "-o", tmp_path, "--reference-from", logdir / "full" / "traj.csv"],
            "log/full/traj.csv: -o would overwrite an input",
        ),
        (["study", "drift-2h", "-o", results, "--config", results / "study.json"], "overwrite"),
    ]
    before = {d: digests(d) for d in (logdir, tmp_path, results)}
    for argv, expect in cases:
        assert expect in fails(capsys, *argv), argv
    assert before == {d: digests(d) for d in (logdir, tmp_path, results)}
    assert sorted(os.listdir(results)) == ["study.json", "summary.html"]
