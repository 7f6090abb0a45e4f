"""The paper's tables and figures from run directories, `jepax report` and `jepax stats`.

- :mod:`jepax.eval.report.build`: `jepax report` (report.md, report.json, figures/).
- :mod:`jepax.eval.report.runs`: the tables and figures over several runs (seeds, budgets).
- :mod:`jepax.eval.report.html`: report.html, self-contained.
- :mod:`jepax.eval.report.labels`: how arms are named and ordered.
- :mod:`jepax.eval.report.config`: the schemas of `jepax report` and `jepax stats`.
"""
