"""Probes of frozen latents, `jepax probe <kind>` (Appendix B).

- :mod:`jepax.eval.probes.latents`: the latents file (`.npz`) that every probe reads;
  :mod:`jepax.eval.probes.encode` writes it from a run and a corpus.
- :mod:`jepax.eval.probes.forecast`: fresh-predictor rollout drift (``forecast.json``).
- :mod:`jepax.eval.probes.decode`: per-group R² of physical targets (``decode.json``).
- :mod:`jepax.eval.probes.rank`: effective rank and rank-controlled drift (``rank.json``).
- :mod:`jepax.eval.probes.imagine`: imagined trajectories of a run's own predictor (Figure 9).
- :mod:`jepax.eval.probes.mlp`: the probe heads and their fit.
- :mod:`jepax.eval.probes.dispatch`: the `jepax probe <kind>` dispatcher;
  :mod:`jepax.eval.probes.config` its schema.
"""
