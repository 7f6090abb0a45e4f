# @package _global_
# The paper's probe protocols (Appendix C): the schema defaults, with the protocol-dependent
# fields (steps, batch, head, cosine) filled from jepax.eval.probes.config.FIT_DEFAULTS.
