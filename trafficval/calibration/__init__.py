"""Calibration: a search of model settings against the data (``trafficval calibrate``).

* :mod:`~trafficval.calibration.space`: the search space (``calibrate.params``), parsed
  and checked;
* :mod:`~trafficval.calibration.score`: the driver split and the score of a set of
  observable models on decision steps (pure functions);
* :mod:`~trafficval.calibration.search`: the search itself, one Ray task per trial,
  Optuna's ask/tell, resumable, and what it writes.

The Python API is :func:`trafficval.calibrate.calibrate`.
"""
