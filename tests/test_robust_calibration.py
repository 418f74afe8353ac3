"""Issue 28, calibration files: an input like every other. A file any source names (a log's
meta.toml too) is never overwritten by an output; a pipe, a device or a directory there is
refused as for every input; its values are validated (docs/robustness.md)."""

from __future__ import annotations

import math
import os
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cli_checks import fails, logdir
from flowodom import run
from flowodom.calibration import read_calibration
from flowodom.calibration.limits import SCALE, SPREAD
from flowodom.errors import InputError
from flowodom.io import read_log

__all__ = ["logdir"]  # the fixture


def curve(**over: Any) -> dict[str, Any]:
    c: dict[str, Any] = {
        "coefficients": [1.0, 0.0, 0.0],
        "covariance": [[1e-4, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        "residual_std": 0.01,
        "height_range_m": [0.1, 1.0],
    }
    return {**c, **over}


def write_cal(path: Path, doc: dict[str, Any]) -> Path:
    path.write_text(tomli_w.dumps({"format": "flowodom-calibration", "version": 1, **doc}))
    return path


def name_in_meta(log: Path, calibration: str | Path) -> None:
    (log / "meta.toml").write_text(
        tomli_w.dumps({"speed": {"scale": "manual", "calibration": str(calibration)}})
    )


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "{log}", "-o", "{cal}"],
        ["run", "{log}", "-o", "{tmp}/t.csv", "--windows", "{cal}"],
        ["report", "{log}", "-o", "{cal}"],
        ["live", "--replay", "{log}", "--rate", "max", "-o", "{cal}"],
        ["calibrate", "batch", "{log}", "-o", "{cal}"],
    ],
    ids=["run -o", "run --windows", "report -o", "live -o", "calibrate batch -o"],
)
def test_the_calibration_a_meta_toml_names_is_an_input(logdir, tmp_path, capsys, argv) -> None:
    cal = write_cal(tmp_path / "cal.toml", {"condition": {"day": curve()}})
    name_in_meta(logdir, cal)
    before = cal.read_bytes()
    args = [a.format(log=logdir, cal=cal, tmp=tmp_path) for a in argv]
    err = fails(capsys, *args)
    assert "would overwrite an input" in err and str(cal) in err
    assert cal.read_bytes() == before


def test_a_shipped_calibration_is_an_input_too(logdir, capsys) -> None:
    """A recording's reader names one (the Crazyflie's): no -o may replace it."""
    from flowodom.calibration import calibration_file

    shipped = calibration_file("flowodom:crazyflie-flowdeck")
    before = shipped.read_bytes()
    assert "would overwrite an input" in fails(capsys, "run", logdir, "-o", shipped)
    assert shipped.read_bytes() == before


@pytest.mark.parametrize("kind", ["/dev/zero", "fifo", "directory"])
def test_a_calibration_path_gets_the_special_file_checks(logdir, tmp_path, capsys, kind) -> None:
    """/dev/zero read until memory ran out, a FIFO blocked forever, a directory blamed the
    output file: each is one line naming the calibration path."""
    if kind == "fifo":
        path = tmp_path / "cal.fifo"
        os.mkfifo(path)
    elif kind == "directory":
        path = tmp_path / "caldir"
        path.mkdir()
    else:
        path = Path(kind)
    name_in_meta(logdir, path)
    out = tmp_path / "t.csv"
    result: list[str] = []
    worker = threading.Thread(
        target=lambda: result.append(fails(capsys, "run", logdir, "-o", out)), daemon=True
    )
    worker.start()
    worker.join(timeout=120)
    assert result, f"hung on a calibration file that is {kind}"
    assert str(path) in result[0] and ("is a" in result[0]) and "t.csv" not in result[0]
    assert not out.exists()


BAD = {
    "scale 1e-300": {"condition": {"day": curve(coefficients=[1e-300, 0.0, 0.0])}},
    "scale 1e300": {"condition": {"day": curve(coefficients=[1e300, 0.0, 0.0])}},
    "scale 0": {"condition": {"day": curve(coefficients=[0.0, 0.0, 0.0])}},
    "negative scale": {"condition": {"day": curve(coefficients=[-1.0, 0.0, 0.0])}},
    "negative at the vertex": {"condition": {"day": curve(coefficients=[1.0, -4.0, 4.0])}},
    "residual_std 1e300": {"condition": {"day": curve(residual_std=1e300)}},
    "residual_std negative": {"condition": {"day": curve(residual_std=-0.1)}},
    "covariance 1e300": {
        "condition": {"day": curve(covariance=[[1e300, 0, 0], [0, 0, 0], [0, 0, 0]])}
    },
    "covariance not PSD": {
        "condition": {"day": curve(covariance=[[1e-4, 0, 0], [0, -1e-2, 0], [0, 0, 0]])}
    },
    "covariance not symmetric": {
        "condition": {"day": curve(covariance=[[1e-4, 1e-3, 0], [0, 1e-4, 0], [0, 0, 0]])}
    },
    "height range reversed": {"condition": {"day": curve(height_range_m=[2.0, 0.1])}},
    "height range negative": {"condition": {"day": curve(height_range_m=[-1.0, 0.1])}},
    "height range 1e300": {"condition": {"day": curve(height_range_m=[0.1, 1e300])}},
    "condition = 5": {"condition": 5},
    "condition.day = 5": {"condition": {"day": 5}},
    "segment = 5": {"segment": 5},
    "segment t_start after t_end": {"segment": [{"t_start": 5.0, "t_end": 1.0, **curve()}]},
    "wheels = 'x'": {"wheels": "x"},
    "wheels slip_std 1e300": {"wheels": {"slip": 0.01, "slip_std": 1e300}},
    "points not finite": {
        "condition": {"day": curve(points_height_m=[math.nan], points_scale=[1])}
    },
}


@pytest.mark.parametrize("name", list(BAD))
def test_calibration_values_are_validated(tmp_path, name) -> None:
    cal = write_cal(tmp_path / "cal.toml", BAD[name])
    with pytest.raises(InputError) as e:
        read_calibration(cal)
    text = str(e.value)
    assert text.startswith(str(cal)) and "\n" not in text and len(text) < 400


@pytest.mark.parametrize("name", ["scale 1e-300", "scale 0", "residual_std 1e300", "condition = 5"])
def test_the_run_refuses_them_in_one_line(logdir, tmp_path, capsys, name) -> None:
    """Were exit 0 with inf/NaN poses, or tracebacks."""
    cal = write_cal(tmp_path / "cal.toml", BAD[name])
    name_in_meta(logdir, cal)
    err = fails(capsys, "run", logdir, "-o", tmp_path / "t.csv")
    assert str(cal) in err
    assert not (tmp_path / "t.csv").exists()


numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1.0, 1.0, 0.5, 2.0, 5e-324]),
)


@st.composite
def calibration_docs(draw: st.DrawFn) -> dict[str, Any]:
    """A calibration file's content: mostly plausible, any number anywhere in its curve."""
    c = curve(
        coefficients=[draw(st.one_of(numbers, st.just(1.0)))]
        + draw(st.lists(numbers, min_size=2, max_size=2)),
        residual_std=draw(st.one_of(numbers, st.just(0.01))),
        height_range_m=sorted(draw(st.lists(st.floats(0.0, 10.0), min_size=2, max_size=2)))
        if draw(st.booleans())
        else draw(st.lists(numbers, min_size=2, max_size=2)),
    )
    var = draw(st.one_of(numbers, st.just(1e-4)))
    c["covariance"] = [
        [var, 0.0, 0.0],
        [0.0, draw(st.one_of(numbers, st.just(0.0))), 0.0],
        [0, 0, 0],
    ]
    return {"condition": {"day": c}}


@settings(
    max_examples=int(os.environ.get("FLOWODOM_HYPOTHESIS_EXAMPLES", "40")),
    derandomize="FLOWODOM_HYPOTHESIS_EXAMPLES" not in os.environ,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(doc=calibration_docs())
def test_any_calibration_file_is_refused_in_one_line_or_gives_a_valid_run(
    logdir, tmp_path, doc
) -> None:
    """Property: reading a calibration file raises one InputError naming it, or gives curves
    whose scale lies within limits.SCALE and whose spreads are finite; and a run with an
    accepted one is finite with a symmetric positive semi-definite covariance."""
    nonfinite = any(
        isinstance(v, float) and not math.isfinite(v)
        for v in [*doc["condition"]["day"]["coefficients"], doc["condition"]["day"]["residual_std"]]
    )
    cal = tmp_path / "cal.toml"
    try:
        write_cal(cal, doc)
    except (ValueError, TypeError):
        return  # TOML cannot hold it
    try:
        got = read_calibration(cal)
    except InputError as e:
        assert str(e).startswith(str(cal)) and "\n" not in str(e)
        return
    assert not nonfinite
    c = got.curves["day"]
    lo, hi = c.height_range
    s = c(np.linspace(lo, hi, 50))
    assert np.all((SCALE[0] <= s) & (s <= SCALE[1]))
    assert 0.0 <= c.residual_std <= SPREAD and np.all(np.isfinite(c.std(np.linspace(lo, hi, 9))))
    name_in_meta(logdir, cal)
    traj = run(read_log(logdir)).trajectory
    assert np.all(np.isfinite(traj.position)) and np.all(np.isfinite(traj.cov_upper))
    cov = traj.cov
    assert np.allclose(cov, np.swapaxes(cov, 1, 2))
    eig = np.linalg.eigvalsh(cov)
    assert np.all(eig >= -1e-12 * np.maximum(eig.max(axis=1, keepdims=True), 1e-300))
