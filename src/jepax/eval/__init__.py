"""Evaluation protocols (Appendix B, C): latents files, forecast / decode / rank probes, stats.

- :mod:`jepax.eval.latents`: the latents file (`.npz`) that every probe reads.
- :mod:`jepax.eval.forecast`: fresh-predictor rollout drift (``forecast.json``).
- :mod:`jepax.eval.decode`: per-group R² of physical targets (``decode.json``).
- :mod:`jepax.eval.rank`: effective rank and rank-controlled drift (``rank.json``).
- :mod:`jepax.eval.stats`: mean ± SD, clustered sign-flip test, exact McNemar.
- :mod:`jepax.eval.probe`: the `jepax probe <kind>` dispatcher; :mod:`jepax.eval.config` its schema.
"""
