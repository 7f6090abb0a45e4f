"""The paper's tables and figures from run directories, `jepax report` and `jepax stats`.

- :mod:`jepax.eval.report.build`: `jepax report` (report.md, report.json, figures/): which
  sections the runs fill, in which order.
- :mod:`jepax.eval.report.load`: run directories, reference control results, the records both
  sections share.
- :mod:`jepax.eval.report.section`: what a section is (a suite family's `report_section`).
- :mod:`jepax.eval.report.multitask`: the multi-task (tabletop) tables and figures, Tables 4-5.
- :mod:`jepax.eval.report.singletask`: the single-task environments' Tables 1-2.
- :mod:`jepax.eval.report.ladder`: the control ladder (where success is lost).
- :mod:`jepax.eval.report.runs`: the tables and figures over several runs (seeds, budgets).
- :mod:`jepax.eval.report.html`: report.html, self-contained.
- :mod:`jepax.eval.report.labels`: how arms are named and ordered.
- :mod:`jepax.eval.report.config`: the schemas of `jepax report` and `jepax stats`.
"""
