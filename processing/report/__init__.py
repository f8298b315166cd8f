"""Validation reports: ``report.html`` (self-contained), ``metrics.json`` and CSVs."""

from processing.report.build import ReportResult, build_report, contact_path_for
from processing.report.html import Report

__all__ = ["Report", "ReportResult", "build_report", "contact_path_for"]
