# jepax stats a=<control.json> b=<control.json> out=<dir>: paired comparison of two control runs.
defaults:
  - stats_schema
  - _self_
