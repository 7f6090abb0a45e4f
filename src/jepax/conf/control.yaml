# jepax control: MPC in the simulator on held-out scenarios. Schema:
# jepax.eval.control.config.ControlConfig; `preset=` selects search/<p> and control/<p>.
defaults:
  - control_schema
  - planner: zcem
  - search: ???
  - control: ???
  - _self_
