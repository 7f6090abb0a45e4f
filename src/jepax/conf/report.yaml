# jepax report: tables and figures from run directories (schema: ReportConfig).
defaults:
  - report_schema
  - _self_
