# jepax probe <kind>: representation probes on a latents file (forecast | decode | rank).
# `preset=` selects conf/probe/<preset>.yaml (budgets only); the default is the paper's protocol.
# The schema (every field, documented) is jepax.eval.probes.config.ProbeConfig.
defaults:
  - probe_schema
  - probe: paper
  - _self_
