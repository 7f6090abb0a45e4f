# jepax collect suite=<pusht|tworoom|cube|reacher>: a corpus from one of LeWM's single-task
# environments. `preset=` selects conf/collect_lewm/<preset>.yaml; the schema (every field,
# documented) is jepax.data.collect_lewm.LeWMCollectConfig.
defaults:
  - collect_lewm_schema
  - collect_lewm: tiny
  - _self_
