# jepax demo: the whole pipeline at one preset (schema: DemoConfig).
defaults:
  - demo_schema
  - _self_
