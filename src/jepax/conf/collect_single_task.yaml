# jepax collect suite=<env>: a corpus from a single-task suite (LeWM's pusht, tworoom, cube,
# reacher, or any registered one: jepax.envs.suites). `preset=` selects conf/collect_single_task/<preset>.yaml; the schema (every field,
# documented) is jepax.collect.single_task.LeWMCollectConfig.
defaults:
  - collect_single_task_schema
  - collect_single_task: ???
  - _self_
