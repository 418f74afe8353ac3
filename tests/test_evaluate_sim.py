"""Acceptance on the simulated moses-lake-night run (the paper's representative 700 m night
traverse): the errors stay inside the trajectory's own predicted 3 sigma, and NEES."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from flowodom import build_config, run
from flowodom import sim as sim_mod
from flowodom.calibration import write_calibration
from flowodom.evaluate import Evaluation, evaluate, exact_reference
from flowodom.log import ReferenceStream


@pytest.fixture(scope="module")
def demo_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    # The demo's system: online scale calibration falling back to the manual night curve
    # from the simulated calibration trials (Fig. 9), everything else from the log's meta.
    calibration = tmp_path_factory.mktemp("cal") / "calibration.toml"
    write_calibration(calibration, sim_mod.manual_calibration(0))
    sim = sim_mod.simulate("moses-lake-night", 0)
    log = sim.log
    cfg = build_config(log.meta, sets=[f"speed.calibration={str(calibration)!r}"])
    traj = run(log, cfg).trajectory
    wheels = run(log, cfg.replace({"speed": {"source": "wheels"}})).trajectory
    every = max(1, round(sim.params["imu"]["rate_hz"] / sim.params["truth"]["rate_hz"]))
    tr = sim.truth
    truth = ReferenceStream(tr.t[::every], tr.position[::every], tr.quat[::every])
    assert log.reference is not None
    evaluations = {
        # Against the exact truth: the reference-noise terms are zero.
        "truth": evaluate(traj, truth, exact_reference(cfg)),
        # Against the simulated GPS-INS, as in the paper, with its declared noise in the bounds.
        "reference": evaluate(traj, log.reference, cfg),
    }
    return {"sim": sim, "flow": traj, "wheels": wheels, "evaluations": evaluations}


@pytest.fixture(scope="module")
def moses_lake(demo_runs: dict[str, Any]) -> dict[str, Evaluation]:
    return demo_runs["evaluations"]


def _distance_error(traj: Any, truth: Any) -> float:
    """Signed distance error while moving (fraction): the estimate's speed against the true."""
    v = np.interp(traj.t, truth.t, truth.speed)
    dt = np.gradient(traj.t)
    moving = np.abs(v) > 1e-3
    return float(np.sum(((traj.speed - v) * dt)[moving]) / np.sum((np.abs(v) * dt)[moving]))


def test_flow_beats_the_wheels_by_the_slip_on_sand_slopes(demo_runs: dict[str, Any]) -> None:
    """docs/simulator.md, "Wheels against flow": the online calibration learns the flow's
    scale from the wheels on level, straight windows, so the flow keeps the wheels' base slip
    (uncorrected here, as in the demo) but not the slip on the hills' flanks, which loose sand
    makes large. Seeds 0-5: the wheels read 0.25-0.58 % longer than the flow (0.32 % here),
    flow +0.29..+1.02 %, wheels +0.73..+1.32 %."""
    tr = demo_runs["sim"].truth
    flow = _distance_error(demo_runs["flow"], tr)
    wheels = _distance_error(demo_runs["wheels"], tr)
    assert 0.002 < wheels - flow < 0.006, (flow, wheels)
    # The wheels read true distance times 1 + the slip ratio, divided by the four wheels'
    # mean radius (0.3 % static error each: 0.15 % on the mean, 2 sigma here): the slip the
    # truth records while driving (1.14 %) explains their error ...
    moving = np.abs(tr.speed) > 1e-3
    w = np.abs(tr.speed[moving])
    slip = float(np.sum(w * tr.slip_ratio[moving]) / np.sum(w))
    assert abs(wheels - slip) < 0.003, (wheels, slip)
    # ... and the slip on slopes the calibration refuses (pitch over 0.025 rad) is what the
    # flow does not inherit: half or more of the gap.
    qw, qx, qy, qz = tr.quat.T
    sin_pitch = 2.0 * (qx * qz - qw * qy)  # -R[2, 0], as the heuristic measures it
    steep = moving & (np.abs(sin_pitch) > 0.025)
    slope_slip = float(np.sum(np.abs(tr.speed[steep]) * tr.slip_ratio[steep]) / np.sum(w))
    assert slope_slip > 0.5 * (wheels - flow), (slope_slip, wheels - flow)


@pytest.mark.parametrize("against", ["truth", "reference"])
def test_errors_inside_predicted_3_sigma_95_percent_of_the_time(
    moses_lake: dict[str, Evaluation], against: str
) -> None:
    e: dict[str, Any] = moses_lake[against].result.to_json()["errors"]
    for k in ("east", "north", "heading"):
        assert e[k]["fraction_inside_3sigma"] >= 0.95, (k, e[k])


def test_nees_within_chi_square_bounds(moses_lake: dict[str, Evaluation]) -> None:
    nees = moses_lake["truth"].result.to_json()["errors"]["nees"]
    assert nees["fraction_below_3sigma_bound"] >= 0.95, nees
    lo, hi = nees["mean_bounds"]
    assert lo <= nees["mean"] <= hi, nees
