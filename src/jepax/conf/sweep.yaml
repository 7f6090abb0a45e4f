# jepax sweep: arms x seeds (x budgets) on one fixed corpus (schema: jepax.sweep.SweepConfig).
defaults:
  - sweep_schema
  - _self_
