"""Evaluation protocols (Appendix B, C), one folder per job, and the statistics they share.

- :mod:`jepax.eval.probes`: frozen-latent probes, `jepax probe <kind>` (latents, forecast,
  decode, rank, imagine).
- :mod:`jepax.eval.control`: closed-loop control in each suite's protocol, `jepax control`.
- :mod:`jepax.eval.report`: the paper's tables and figures, `jepax report` and `jepax stats`.
- :mod:`jepax.eval.stats`: mean ± SD, clustered sign-flip test, exact McNemar.
"""
