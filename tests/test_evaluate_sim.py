"""Acceptance on the simulated moses-lake-night run (the paper's representative 700 m night
traverse): the errors stay inside the trajectory's own predicted 3 sigma, and NEES."""

from __future__ import annotations

from typing import Any

import pytest

from flowodom import build_config, run
from flowodom import sim as sim_mod
from flowodom.calibration import write_calibration
from flowodom.evaluate import Evaluation, evaluate, exact_reference
from flowodom.log import ReferenceStream


@pytest.fixture(scope="module")
def moses_lake(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Evaluation]:
    # The demo's system: online scale calibration falling back to the manual night curve
    # from the simulated calibration trials (Fig. 9), everything else from the log's meta.
    calibration = tmp_path_factory.mktemp("cal") / "calibration.toml"
    write_calibration(calibration, sim_mod.manual_calibration(0))
    sim = sim_mod.simulate("moses-lake-night", 0)
    log = sim.log
    cfg = build_config(log.meta, sets=[f"speed.calibration={str(calibration)!r}"])
    traj = run(log, cfg).trajectory
    every = max(1, round(sim.params["imu"]["rate_hz"] / sim.params["truth"]["rate_hz"]))
    tr = sim.truth
    truth = ReferenceStream(tr.t[::every], tr.position[::every], tr.quat[::every])
    assert log.reference is not None
    return {
        # Against the exact truth: the reference-noise terms are zero.
        "truth": evaluate(traj, truth, exact_reference(cfg)),
        # Against the simulated GPS-INS, as in the paper, with its declared noise in the bounds.
        "reference": evaluate(traj, log.reference, cfg),
    }


@pytest.mark.parametrize("against", ["truth", "reference"])
def test_errors_inside_predicted_3_sigma_95_percent_of_the_time(
    moses_lake: dict[str, Evaluation], against: str
) -> None:
    e: dict[str, Any] = moses_lake[against].metrics["errors"]
    for k in ("east", "north", "heading"):
        assert e[k]["fraction_inside_3sigma"] >= 0.95, (k, e[k])


def test_nees_within_chi_square_bounds(moses_lake: dict[str, Evaluation]) -> None:
    nees = moses_lake["truth"].metrics["errors"]["nees"]
    assert nees["fraction_below_3sigma_bound"] >= 0.95, nees
    lo, hi = nees["mean_bounds"]
    assert lo <= nees["mean"] <= hi, nees
