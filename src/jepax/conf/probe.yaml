# jepax probe <kind>: representation probes on a latents file (forecast | decode | rank).
# `preset=` selects conf/probe/<preset>.yaml (budgets only; default jepax.conf.DEFAULT_PRESET).
# The schema (every field, documented) is jepax.eval.probes.config.ProbeConfig.
defaults:
  - probe_schema
  - probe: ???
  - _self_
