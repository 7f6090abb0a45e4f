"""Evaluation protocols (Appendix B, C), one folder per job.

- :mod:`jepax.eval.probes`: frozen-latent probes, `jepax probe <kind>` (latents, forecast,
  decode, rank, imagine).
- :mod:`jepax.eval.control`: closed-loop control in each suite's protocol, `jepax control`.
- :mod:`jepax.eval.report`: the paper's tables and figures, `jepax report` and `jepax stats`.

The statistics they share (mean ± SD, clustered sign-flip test, exact McNemar, Wilson
intervals) are :mod:`jepax.stats`, below them: the convergence rule uses them too.
"""
