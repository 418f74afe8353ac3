"""A log directory's flow kind (issue 25, item 4): the configuration decides wherever it is
given (--set, --config, meta.toml), the columns wx, wy alone suggest angular, and a table
without the kind's columns is an error that names `[flow] kind`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cli_checks import fails
from flowodom.cli import main
from flowodom.io import ReadOptions, read_log, write_log_dir
from synth import planar_log


def _angular_dir(tmp_path: Path, meta: str | None) -> Path:
    """A log directory whose flow.csv has wx, wy (renamed from a metric log's vx, vy)."""
    d = tmp_path / "log"
    write_log_dir(planar_log(duration=3.0, speed=0.3, height=0.5), d)
    flow = d / "flow.csv"
    lines = flow.read_text().splitlines()
    flow.write_text("\n".join([lines[0].replace("vx", "wx").replace("vy", "wy"), *lines[1:], ""]))
    (d / "meta.toml").unlink(missing_ok=True)
    if meta is not None:
        (d / "meta.toml").write_text(meta)
    return d


def test_wx_wy_columns_alone_suggest_angular(tmp_path: Path) -> None:
    log = read_log(_angular_dir(tmp_path, None))
    assert log.flow.kind == "angular"


def test_the_configuration_decides_over_meta_toml(tmp_path: Path) -> None:
    d = _angular_dir(tmp_path, '[flow]\nkind = "metric"\n')
    log = read_log(d, ReadOptions(flow_kind="angular"))
    assert log.flow.kind == "angular"
    raw = np.genfromtxt(d / "flow.csv", delimiter=",", names=True)
    np.testing.assert_array_equal(log.flow.v[:, 0], raw["wx"])


@pytest.mark.parametrize("output", ["traj.csv", "traj.parquet"])  # chunked and whole
def test_set_flow_kind_reaches_the_reader(tmp_path: Path, output: str) -> None:
    d = _angular_dir(tmp_path, '[flow]\nkind = "metric"\n')
    out = tmp_path / output
    assert main(["run", str(d), "-o", str(out), "--set", "flow.kind=angular"]) == 0
    cfg = tmp_path / "c.toml"
    cfg.write_text('[flow]\nkind = "angular"\n')
    assert main(["run", str(d), "-o", str(out), "--config", str(cfg)]) == 0


def test_missing_columns_name_flow_kind(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = _angular_dir(tmp_path, '[flow]\nkind = "metric"\n')
    line = fails(capsys, "run", d, "-o", tmp_path / "t.csv")
    assert "missing column(s) vx, vy (has: t, wx, wy, height" in line
    assert "[flow] kind = 'metric' reads vx, vy" in line
    assert "--set flow.kind=angular" in line
