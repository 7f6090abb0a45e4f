# z-CEM: CEM over the action-VAE latent (Appendix G). Needs planner.prior=<dir written by
# `jepax train-action-prior`>. Schema: jepax.plan.config.PlannerConfig.
defaults:
  - schema
  - _self_
name: zcem
