"""The estimator: the paper's section 2 as one compiled step per sample, and its set-up.

Its modules, bottom to top (pyproject.toml's contract "The estimator's own layers"):
`tilt` and `stationary` (section 2.2's tilt pair and stationary verdict), `attitude` (eq. 5),
`speed` (eq. 3), `covariance` (eq. 6), `gaps`, `aiding` (the heading and attitude aids),
`saturation` and `gyro_units`, `odometry` (`step`, eq. 4, and the compiled merge of streams)
and `params` (the step's parameter vector from a configuration),
`merge` (a log's streams chunk by chunk) and `start` (the set-up both drivers share). The
state and parameter layouts (`flowodom.state`, `flowodom.parameters`) and the calibration's
compiled windows (`flowodom.calibration`) sit below it; the drivers `flowodom.batch` and
`flowodom.stream` above it. Nothing is imported here: `import flowodom.estimator.x` loads
only what x needs.
"""
