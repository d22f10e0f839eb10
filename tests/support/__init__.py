"""Helpers shared by the test modules (not tests themselves; not fixtures: see conftest.py).

Imported as ``from support.<module> import ...``: pytest puts ``tests/`` on
``sys.path`` (``tests`` has no ``__init__.py``, the default ``prepend`` import mode).

* :mod:`support.ngsim`: small NGSIM trajectory files (the FHWA columns, in feet, in
  every layout the readers accept) whose every value is known by construction; for
  the ingest and decision-step tests; :func:`~support.ngsim.literal_config` is the
  literal procedure (no censored edges, raw speeds, 0.1 m/s stable band) that the
  tests of the mechanics on such tracks run with.
* :mod:`support.validation`: the two inputs of a validation, tiny decision-step
  tables and policies whose comparisons are known; for the validate, report,
  policy-file and train tests.
* :mod:`support.soda_server`: :class:`~support.soda_server.FakeSoda`, a local
  stand-in for the data.transportation.gov SODA endpoint with fault injection; for
  the download tests.
* :mod:`support.numpy_sim`: :class:`~support.numpy_sim.NumpyBatchedSim`, the
  simulator step composed of the numpy definitions of its parts, which the compiled
  kernels must match bit for bit; for the simulator tests.
"""
