"""Producers of corpora, above the environments: they step or read an environment and write the
corpus format of `jepax.data`.

- :mod:`jepax.collect.tabletop`: `jepax collect` for the tabletop suite (waypoint experts at
  calibrated noise tiers, :mod:`jepax.collect.calibrate`; settings :mod:`jepax.collect.config`).
- :mod:`jepax.collect.single_task`: `jepax collect suite=<env>` for a single-task suite.
- :mod:`jepax.collect.lewm_import`: `jepax import-lewm`, LeWM's released HDF5 files.
- :mod:`jepax.collect.merge`: the last stage of each, which writes the manifest.
"""
