"""`nullspace-balance report`: the paper's experiments rerun in one command (issue 14, item 1).

`experiments` is the catalogue (each claim quoted from the paper, the run that measures it, the
criterion of its verdict), `runner` runs them through the run executor and judges them, `render`
writes report.md and the self-contained report.html.
"""

from nullspace_balance.report.render import render_html, render_markdown, write_report
from nullspace_balance.report.runner import (
    ReportPlan,
    ReportResult,
    check_report_dir,
    exit_status,
    plan_report,
    run_report,
)

__all__ = [
    "ReportPlan",
    "ReportResult",
    "check_report_dir",
    "exit_status",
    "plan_report",
    "render_html",
    "render_markdown",
    "run_report",
    "write_report",
]
