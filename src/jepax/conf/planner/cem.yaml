# Action-space CEM (LeWM's planner). Schema: jepax.plan.config.PlannerConfig; the budget is
# planner.search (conf/search/<preset>.yaml, the paper's 300 x 30 x 30 by default).
defaults:
  - schema
  - _self_
name: cem
