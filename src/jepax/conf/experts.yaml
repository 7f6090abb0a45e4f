# jepax experts: success of the scripted experts (schema: jepax.envs.tabletop.config.ExpertsConfig)
defaults:
  - experts_schema
  - _self_
