# jepax demo: the whole pipeline at one preset (schema: DemoConfig). `preset=` selects
# conf/demo/<preset>.yaml (the demo's training budget and jobs) and is passed to every stage.
defaults:
  - demo_schema
  - demo: ???
  - _self_
