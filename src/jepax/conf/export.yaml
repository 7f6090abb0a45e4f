# `jepax export run=<run dir | LeWM checkpoint> out=<folder> [layout=swm|lewm-repo]`:
# re-write a model as a LeWM checkpoint; schema jepax.models.lewm_interop.ExportConfig.
defaults:
  - export_schema
  - _self_
