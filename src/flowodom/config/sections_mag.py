"""The configuration table's magnetometer section: its mounting and its iron calibration
(`schema.SCHEMA`)."""

from __future__ import annotations

from .key import Key

MAG: dict[str, tuple[str, dict[str, Key]]] = {
    "mag": (
        "The magnetometer (docs/magnetometer.md): its mounting on the body and its iron.",
        {
            "mount_rpy_deg": Key(
                [0.0, 0.0, 0.0],
                "rotation from the magnetometer's frame to the body frame as roll, pitch, yaw "
                "(deg, ZYX), after the reader's own frame conversion (an autopilot's FRD is "
                "already FLU)",
                domain="[-360, 360]",
            ),
            "calibration": Key(
                "",
                "calibration file whose [mag] table corrects the iron (`flowodom calibrate "
                "mag`); empty: the [speed] calibration file's [mag] table when it has one",
            ),
        },
    ),
}
