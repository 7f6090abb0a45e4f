# jepax control on a single-task corpus (LeWM's Push-T, Two-Room, Cube, Reacher, ...), LeWM's
# protocol: CEM, goal offset 25 env steps, budget 50, N = 150. Schema:
# jepax.eval.control.single_task.LeWMControlConfig; `preset=` selects search/<p> and control_single_task/<p>.
defaults:
  - control_single_task_schema
  - planner: cem
  - search: ???
  - control_single_task: ???
  - _self_
