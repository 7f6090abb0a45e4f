# jepax collect: generate the tabletop corpus. `preset=` selects conf/collect/<preset>.yaml;
# the schema (every field, documented) is jepax.collect.config.CollectConfig.
defaults:
  - collect_schema
  - collect: ???
  - _self_
