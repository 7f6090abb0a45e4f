"""Closed-loop control, `jepax control` (Appendix C): a planner in an MPC loop in the simulator.

- :mod:`jepax.eval.control.mpc`: what every harness shares (a scenario's corpus rows, the
  batched MPC loop, the expert replay, outcome records, the planner of a config).
- :mod:`jepax.eval.control.tabletop`: the tabletop suite's harness (per-family scenarios from
  :mod:`jepax.envs.tabletop.scenarios`, z-CEM through an action prior).
- :mod:`jepax.eval.control.single_task`: LeWM's protocol on a single-task suite (CEM, a goal a
  fixed number of env steps ahead, a budget).
- :mod:`jepax.eval.control.paired`: re-running scenarios where one method succeeded and the
  other failed (`jepax stats rollouts=`).
- :mod:`jepax.eval.control.config`: the schema of `jepax control`.
"""
