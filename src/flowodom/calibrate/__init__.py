"""Calibrating from whole logs (the `calibrate` command's fits): clients of the drivers, as
evaluation is, above them in the layers.

`runs`: manual calibration runs (paper Fig. 9), each dead-reckoned with scale 1 through
`batch.run`; `reference`: windows of a scale-1 run against a motion-capture or GPS reference
and one curve per condition; `maglog`: a log's magnetometer in the body frame (the estimator's
own specific force for the tilt) and its iron. What they fit is `flowodom.calibration`'s:
curves, the calibration file, the iron's fits, the windows' verdicts.
"""
