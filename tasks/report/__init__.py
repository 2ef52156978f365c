"""The validation report of an order: figures, HTML + JSON rendering, Prefect artifact text."""

from tasks.report.render import REPORT_HTML, REPORT_JSON, build_report, check_equivalent, report_markdown

__all__ = ["REPORT_HTML", "REPORT_JSON", "build_report", "check_equivalent", "report_markdown"]
