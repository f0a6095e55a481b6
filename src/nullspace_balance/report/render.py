"""The report's two renderings: `report.md` (figures as relative links) and `report.html`
(self-contained: figures embedded as base64 PNG data URIs, inline CSS, no script). Stdlib only:
every text that comes from outside this module (quotes, metric names and values, error messages,
overrides) goes through `html.escape` or `md_cell`."""

from __future__ import annotations

import base64
import html
import math
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from nullspace_balance.report.experiments import CheckOutcome, metric_value
from nullspace_balance.report.runner import (
    FIGURES_DIR,
    RUNS_DIR,
    ExperimentOutcome,
    ReportResult,
    summary_metrics,
)
from nullspace_balance.runs import RunFolder

VERDICT_COLOURS: Mapping[str, str] = {
    "holds": "#1a7f37",
    "partly": "#b35900",
    "does not hold": "#c62828",
    "error": "#6a1b9a",
    "not run": "#616161",
}


def format_value(value: Any) -> str:
    """A metric as shown: 4 significant digits, true/false, n/a for a missing value."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else str(value)
    if isinstance(value, Mapping):
        return ", ".join(f"{k}={format_value(v)}" for k, v in value.items())
    return str(value)


def headline(outcome: ExperimentOutcome) -> str:
    """Our figure for the summary table: the experiment's headline metrics with their units."""
    if outcome.status != "ok":
        text = " ".join((outcome.error or outcome.status).split())
        return text if len(text) <= 160 else text[:157] + "..."
    parts = []
    for label, path, unit in outcome.experiment.headline:
        value = format_value(metric_value(outcome.metrics, path))
        parts.append(f"{label} {value}{' ' + unit if unit else ''}")
    return "; ".join(parts)


def check_line(c: CheckOutcome) -> tuple[str, str, str, str]:
    """(criterion, value, bound, pass/fail) of one check."""
    passed = "pass" if c.passed else ("fail: " + c.note if c.note else "fail")
    return c.check.describe(), format_value(c.value), format_value(c.bound), passed


def _settings(o: ExperimentOutcome) -> list[tuple[str, str]]:
    p = o.planned
    kind = p.experiment.kind
    tasks = f" (sum of its {o.tasks} tasks)" if o.tasks > 1 else ""
    return [
        ("run", f"scenario {p.experiment.scenario}" if kind == "scenario" else kind),
        ("seed", str(p.setting.seed)),
        ("duration", "n/a" if p.duration_s is None else f"{p.duration_s:g} s"),
        ("scenario defaults", " ".join(p.defaults) or "none"),
        ("overrides", " ".join(p.overrides) if p.overrides else "none (defaults)"),
        ("alone", p.reproduce()),
        ("config sha256", p.config_sha256[:16]),
        ("run folder", o.run_dir + "/"),
        ("wall time", f"{o.wall_time_s:.1f} s{tasks}"),
    ]


def _checks_summary(o: ExperimentOutcome) -> str:
    if o.status != "ok":
        return o.status
    return f"{sum(c.passed for c in o.checks)} of {len(o.checks)} checks pass"


def _shown_metrics(o: ExperimentOutcome) -> list[tuple[str, str]]:
    paths = [path for _, path, _ in o.experiment.headline] + list(o.experiment.shown)
    seen: list[str] = []
    for path in paths:
        if path not in seen:
            seen.append(path)
    return [(path, format_value(metric_value(o.metrics, path))) for path in seen]


# --- markdown ------------------------------------------------------------------------------------


def md_cell(text: str) -> str:
    """Text safe in markdown: one line, pipes escaped (a table cell stays one cell), a `<` that
    could open an HTML tag written as `&lt;` (`x <= 1` stays as it is)."""
    line = " ".join(str(text).split()).replace("|", "\\|")
    return re.sub(r"<(?=[A-Za-z/!?])", "&lt;", line)


def _md_table(headers: tuple[str, ...], rows: Sequence[tuple[str, ...]]) -> list[str]:
    out = ["| " + " | ".join(headers) + " |", "|" + " --- |" * len(headers)]
    out += ["| " + " | ".join(md_cell(c) for c in row) + " |" for row in rows]
    return out


def _title(result: ReportResult) -> str:
    return "nullspace_balance: the paper, reproduced" + (" (quick)" if result.plan.quick else "")


def render_markdown(result: ReportResult) -> str:
    """report.md: the header, the summary table, one section per experiment."""
    lines = [f"# {_title(result)}", ""]
    lines += _md_table(("report", ""), [(k, v) for k, v in _header_rows(result)])
    lines += ["", "## Summary", ""]
    lines += _md_table(
        ("experiment", "paper", "claim", "our figure", "verdict"),
        [
            (
                o.experiment.name,
                o.experiment.paper_ref,
                o.experiment.claim_short,
                headline(o),
                o.verdict,
            )
            for o in result.outcomes
        ],
    )
    for o in result.outcomes:
        e = o.experiment
        lines += ["", f"## {md_cell(e.name)}: {md_cell(e.title)} ({md_cell(e.paper_ref)})", ""]
        lines += [f"**Verdict: {o.verdict}** ({_checks_summary(o)})", ""]
        for q in e.quotes:
            lines += [f'> "{md_cell(q.text)}" ({md_cell(q.where)})', ""]
        if e.note:
            lines += [md_cell(e.note), ""]
        if o.status != "ok":
            lines += [f"Error: `{md_cell(o.error)}`", ""]
        else:
            lines += _md_table(("metric", "value"), _shown_metrics(o))
            lines += [
                "",
                "Criterion (every check passes: holds; none: does not hold; else partly):",
                "",
            ]
            lines += _md_table(
                ("check", "value", "bound", "result"), [check_line(c) for c in o.checks]
            )
            lines += [""]
            for rel in o.figures:
                lines += [f"![{md_cell(rel.rsplit('/', 1)[-1])}]({rel})", ""]
        lines += _md_table(("setting", ""), _settings(o))
    return "\n".join(lines) + "\n"


def _header_rows(result: ReportResult) -> list[tuple[str, str]]:
    plan = result.plan
    verdicts: list[str] = [o.verdict for o in result.outcomes]
    counts = ", ".join(f"{verdicts.count(v)} {v}" for v in VERDICT_COLOURS if verdicts.count(v))
    return [
        ("package version", result.package_version),
        ("date (UTC)", result.started_utc),
        ("command", " ".join(result.command_line)),
        ("report", "quick (reduced durations and grids)" if plan.quick else "full"),
        ("config file", plan.config_file or "none"),
        ("overrides for every experiment", " ".join(plan.user_overrides) or "none"),
        ("verdicts", counts + (" (interrupted)" if result.interrupted else "")),
        ("wall time", f"{result.wall_time_s:.1f} s"),
    ]


# --- html ----------------------------------------------------------------------------------------

_CSS = """
body { font-family: sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; }
blockquote { border-left: 4px solid #999; margin: 0.6em 0; padding: 0.2em 1em; color: #444; }
.verdict { font-weight: bold; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.4em 0; }
code { background: #f3f3f3; padding: 0 0.2em; }
"""


def _esc(text: object) -> str:
    return html.escape(str(text), quote=True)


def _html_table(
    headers: tuple[str, ...], rows: Sequence[tuple[str, ...]], raw_last: bool = False
) -> str:
    head = "".join(f"<th>{_esc(h)}</th>" for h in headers)
    body = []
    for row in rows:
        cells = [f"<td>{_esc(c)}</td>" for c in row]
        if raw_last:  # the last cell is markup built here (a verdict badge)
            cells[-1] = f"<td>{row[-1]}</td>"
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _badge(verdict: str) -> str:
    colour = VERDICT_COLOURS.get(verdict, "#000")
    return f'<span class="verdict" style="color:{colour}">{_esc(verdict)}</span>'


def png_data_uri(data: bytes) -> str:
    """A PNG as a data URI (base64)."""
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def render_html(result: ReportResult, read_png: Callable[[str], bytes]) -> str:
    """report.html, self-contained: `read_png(rel)` gives the bytes of each figure (a path
    relative to the report folder), embedded as a data URI."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{_esc(_title(result))}</title><style>{_CSS}</style></head><body>",
        f"<h1>{_esc(_title(result))}</h1>",
        _html_table(("report", ""), _header_rows(result)),
        "<h2>Summary</h2>",
        _html_table(
            ("experiment", "paper", "claim", "our figure", "verdict"),
            [
                (
                    o.experiment.name,
                    o.experiment.paper_ref,
                    o.experiment.claim_short,
                    headline(o),
                    _badge(o.verdict),
                )
                for o in result.outcomes
            ],
            raw_last=True,
        ),
    ]
    for o in result.outcomes:
        e = o.experiment
        parts.append(
            f'<h2 id="{_esc(e.name)}">{_esc(e.name)}: {_esc(e.title)} ({_esc(e.paper_ref)})</h2>'
        )
        parts.append(f"<p>Verdict: {_badge(o.verdict)} ({_esc(_checks_summary(o))})</p>")
        for q in e.quotes:
            parts.append(f"<blockquote>&ldquo;{_esc(q.text)}&rdquo; ({_esc(q.where)})</blockquote>")
        if e.note:
            parts.append(f"<p>{_esc(e.note)}</p>")
        if o.status != "ok":
            parts.append(f"<p>Error: <code>{_esc(o.error)}</code></p>")
        else:
            parts.append(_html_table(("metric", "value"), _shown_metrics(o)))
            parts.append(
                "<p>Criterion (every check passes: holds; none: does not hold; else partly):</p>"
            )
            parts.append(
                _html_table(
                    ("check", "value", "bound", "result"), [check_line(c) for c in o.checks]
                )
            )
            for rel in o.figures:
                parts.append(
                    f'<figure><img alt="{_esc(rel)}" src="{png_data_uri(read_png(rel))}">'
                    f"<figcaption>{_esc(rel.rsplit('/', 1)[-1])}</figcaption></figure>"
                )
        parts.append(_html_table(("setting", ""), _settings(o)))
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(folder: RunFolder, result: ReportResult) -> None:
    """Into the report's run folder: report.md, report.html, metrics.json (verdicts and checks)
    and timing.json; every file of the experiments' run folders and figures is listed in run.json
    (so the next report into the folder replaces them)."""
    root = folder.path
    for rel in sorted(
        p.relative_to(root).as_posix()
        for sub in (RUNS_DIR, FIGURES_DIR)
        if (root / sub).is_dir()
        for p in (root / sub).rglob("*")
        if p.is_file()
    ):
        folder.record(rel)
    folder.write_metrics(summary_metrics(result))
    folder.write_text("report.md", render_markdown(result))
    folder.write_text("report.html", render_html(result, lambda rel: (root / rel).read_bytes()))
