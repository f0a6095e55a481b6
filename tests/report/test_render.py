"""The renderings: text from outside (quotes, metric values, error messages, overrides) is escaped
in the HTML and in markdown tables; every figure is embedded once as a PNG data URI; the summary
has one row per experiment with its verdict; the exit status names what failed."""

from __future__ import annotations

import base64
import dataclasses
import html.parser
import re
from pathlib import Path

import pytest

from nullspace_balance.config import load_config
from nullspace_balance.report.experiments import EXPERIMENTS, Check, Quote
from nullspace_balance.report.render import md_cell, render_html, render_markdown
from nullspace_balance.report.runner import (
    ExperimentOutcome,
    PlannedExperiment,
    ReportPlan,
    ReportResult,
    _outcome,
    exit_status,
)

PNG = b"\x89PNG\r\n\x1a\n" + b"\x00<script>\x00" * 10
EVIL = '<script>alert("x")</script> & | `tick`'


def _planned(index: int, **changes: object) -> PlannedExperiment:
    exp = dataclasses.replace(EXPERIMENTS[index], **changes)
    config = load_config()
    return PlannedExperiment(
        exp, exp.full, config, 10.0, (f"sensors.tilt_offset_deg=0.5 {EVIL}",), "ab" * 32
    )


def _result(outcomes: list[ExperimentOutcome]) -> ReportResult:
    plan = ReportPlan(Path("/tmp/x"), False, tuple(o.planned for o in outcomes), None, (EVIL,))
    return ReportResult(
        plan, tuple(outcomes), "0.1.0", "2026-01-01T00:00:00+00:00", 1.0, False, ("nb", EVIL)
    )


def _outcomes() -> list[ExperimentOutcome]:
    evil_quote = Quote(f"sec. {EVIL}", (f"quoted {EVIL}",))
    ok = _planned(
        0,
        quotes=(evil_quote,),
        title=EVIL,
        checks=(Check("x", "<=", 1.0), Check("y", ">=", 1.0)),
        headline=(("x", "x", "m"),),
        shown=("label",),
    )
    holds = _outcome(
        ok,
        "ok",
        {"x": 0.5, "y": 2.0, "label": EVIL},
        ["figures/a.png", "figures/b.png"],
        "",
        1.0,
        1,
    )
    partly = _outcome(
        _planned(1, name="second"),
        "ok",
        {"fell": False, "settling_time_s": 9.0},
        ["figures/c.png"],
        "",
        1.0,
        1,
    )
    broken = _outcome(_planned(2, name="third"), "error", {}, [], f"failed: {EVIL}", 0.5, 1)
    return [holds, partly, broken]


class _Collector(html.parser.HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.images: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        if tag == "img":
            self.images.append(dict(attrs)["src"] or "")


def test_html_escapes_outside_text_and_embeds_every_figure_once() -> None:
    outcomes = _outcomes()
    read: list[str] = []

    def read_png(rel: str) -> bytes:
        read.append(rel)
        return PNG

    page = render_html(_result(outcomes), read_png)
    parsed = _Collector()
    parsed.feed(page)
    assert "script" not in parsed.tags and "<script" not in page
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp;" in page
    assert sorted(read) == ["figures/a.png", "figures/b.png", "figures/c.png"]
    assert len(parsed.images) == 3
    for src in parsed.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1]) == PNG
    assert not re.search(r'(src|href)="(?!data:)', page)  # nothing external
    assert "<link" not in page


def test_the_summary_has_one_row_per_experiment_with_its_verdict() -> None:
    outcomes = _outcomes()
    assert [o.verdict for o in outcomes] == ["holds", "partly", "error"]
    md = render_markdown(_result(outcomes))
    summary = md.split("## Summary", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in summary.splitlines() if line.startswith("| ") and "---" not in line][
        1:
    ]
    assert len(rows) == 3
    assert [row.rstrip(" |").rsplit("| ", 1)[-1] for row in rows] == ["holds", "partly", "error"]
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert links == ["figures/a.png", "figures/b.png", "figures/c.png"]


def _cells(line: str) -> int:
    return len(re.split(r"(?<!\\)\|", line)) - 2


def test_markdown_cells_keep_a_table_a_table_and_open_no_tag() -> None:
    assert md_cell("a | b\nc") == "a \\| b c"
    assert md_cell("x <= 1 <b>") == "x <= 1 &lt;b>"
    md = render_markdown(_result(_outcomes()))
    tables = 0
    width = 0
    for line in md.splitlines():
        if not line.startswith("|"):
            width = 0
            continue
        if width == 0:
            width, tables = _cells(line), tables + 1
        assert _cells(line) == width, line
    assert tables >= 9  # header, summary, per experiment: metrics, checks, settings
    assert "<script" not in md and "&lt;script>" in md


def test_exit_status_names_what_failed() -> None:
    holds, partly, broken = _outcomes()
    assert exit_status(_result([holds])) == (0, "succeeded", None)
    code, status, message = exit_status(_result([holds, partly]))
    assert (code, status) == (3, "failed_criterion") and "second (partly)" in (message or "")
    code, status, message = exit_status(_result([holds, partly, broken]))
    assert (code, status) == (1, "failed") and "third" in (message or "")


@pytest.mark.parametrize("status", ["error", "not run"])
def test_an_experiment_that_did_not_finish_has_no_checks(status: str) -> None:
    o = _outcome(_planned(1), status, {}, [], "why", 0.0, 1)  # type: ignore[arg-type]
    assert o.verdict == status and o.checks == ()
