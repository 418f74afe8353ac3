"""The configuration table's magnetometer section: its mounting and its iron calibration
(`schema.SCHEMA`)."""

from __future__ import annotations

import math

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
            "online_iron": Key(
                "auto",
                "refine the hard iron while running, from the site's field (the geomagnetic "
                "model's strength and inclination, which any heading must show once levelled "
                "by the estimated tilt); its uncertainty weakens the headings it would turn "
                "until the vehicle has turned enough to see it. auto: once 20 samples in a row "
                "failed the field checks (the iron is off); on: always; off: never; none "
                "without the site's field",
                ("auto", "on", "off"),
            ),
            "iron_prior_uT": Key(
                math.nan,
                "1-sigma of the hard iron left at the start (uT, each axis); nan: 2 with a "
                "calibration's iron and online_iron = on, else 20 (a vehicle's is often 5-50; "
                "auto starts only when the calibration is known to be off)",
                domain="[0, 1e4]",
            ),
            "iron_noise_uT": Key(
                1.0,
                "1-sigma of one sample's field against the site's once corrected (uT): the "
                "sensor's noise, the motors' and the soft iron's residual fields",
                domain="(0, 1e4]",
            ),
            "iron_walk_uT": Key(
                0.01,
                "random walk of the hard iron (uT per sqrt(s)): a battery swapped, a payload "
                "moved; 0.01 lets it move 0.6 uT in an hour",
                domain="[0, 1e3]",
            ),
        },
    ),
}
