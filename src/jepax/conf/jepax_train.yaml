# Primary config of `jepax train` (composed by jepax.train.compose_config).
# The schema (field names, types, paper defaults) is jepax.train.RunConfig; the model/ and
# train/ groups are size presets that only override sizes. `preset=<name>` selects both.
defaults:
  - jepax_train_schema
  - model: ???
  - train: ???
  - _self_
