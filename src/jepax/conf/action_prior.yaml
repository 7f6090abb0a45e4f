# Primary config of `jepax train-action-prior`. The schema (every field, documented, paper
# defaults) is jepax.plan.config.ActionPriorRunConfig; prior/<preset>.yaml overrides the budget.
defaults:
  - action_prior_schema
  - prior: ???
  - _self_
