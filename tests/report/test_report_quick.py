"""`nullspace-balance report --quick` end to end (issue 14 item 1 acceptance), in a subprocess as a
user runs it: the HTML exists and embeds every figure the report lists, the summary has one row
per experiment with a verdict, report.md's links resolve, every quote is in the paper, each
experiment has its run folder; and Ctrl-C writes a report of what finished (exit 130)."""

from __future__ import annotations

import base64
import json
import re
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from nullspace_balance.report.experiments import EXPERIMENTS, Quote

VERDICTS = ("holds", "partly", "does not hold", "error", "not run")


def _summary_rows(md: str) -> list[list[str]]:
    summary = md.split("## Summary", 1)[1].split("\n## ", 1)[0]
    lines = [ln for ln in summary.splitlines() if ln.startswith("| ") and "---" not in ln][1:]
    return [[c.strip() for c in re.split(r"(?<!\\)\|", ln)[1:-1]] for ln in lines]


@pytest.mark.acceptance
def test_quick_report(
    tmp_path: Path,
    paper_text_if_here: str | None,
    start_cli: Callable[[list[str]], subprocess.Popen[str]],
) -> None:
    out = tmp_path / "report"
    proc = start_cli(["report", "--quick", "--out", str(out)])
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stdout + stderr  # every claim holds on the quick set
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "succeeded" and run["exit_code"] == 0 and run["quick"] is True
    names = [e.name for e in EXPERIMENTS]
    assert run["experiments"] == names

    md = (out / "report.md").read_text()
    rows = _summary_rows(md)
    assert [r[0] for r in rows] == names  # one row per experiment ...
    assert all(r[-1] in VERDICTS for r in rows)  # ... with its verdict
    assert all(r[-1] == "holds" for r in rows)

    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert links and len(set(links)) == len(links)
    for rel in links:  # relative links that resolve
        assert not Path(rel).is_absolute() and (out / rel).is_file(), rel
    assert sorted(links) == sorted(
        p.relative_to(out).as_posix() for p in (out / "figures").glob("*.png")
    )

    page = (out / "report.html").read_text()
    uris = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(uris) == len(links)  # every figure listed is embedded, none twice
    embedded = {base64.b64decode(u) for u in uris}
    assert embedded == {(out / rel).read_bytes() for rel in links}
    assert not re.search(r'(src|href)="(?!data:)', page) and "<script" not in page

    for e in EXPERIMENTS:  # the quotes as rendered are the paper's
        for q in e.quotes:
            if paper_text_if_here is not None:
                rendered = Quote(q.where, tuple(q.text.split(" [...] ")))
                assert rendered.missing_from(paper_text_if_here) == []
            assert q.text.split(" [...] ")[0] in md.replace("\\|", "|")
        folder = out / "runs" / e.name
        sub = json.loads((folder / "run.json").read_text())
        assert sub["experiment"] == e.name and sub["status"] in ("succeeded", "failed_criterion")
        assert (folder / "metrics.json").is_file() and (folder / "config.toml").is_file()
        assert (folder / "timeseries.csv").is_file()
        assert list((folder / "figures").glob("*.png"))

    metrics = json.loads((out / "metrics.json").read_text())
    assert {metrics[n]["verdict"] for n in names} == {"holds"}
    assert "wall_time_s" in json.loads((out / "timing.json").read_text())


@pytest.mark.acceptance
def test_ctrl_c_writes_a_report_of_what_finished(
    tmp_path: Path, start_cli: Callable[[list[str]], subprocess.Popen[str]]
) -> None:
    out = tmp_path / "report"
    proc = start_cli(["report", "--quick", "--out", str(out), "--workers", "1"])
    try:
        deadline = time.monotonic() + 300.0
        finished = 0
        while finished < 1 and time.monotonic() < deadline:  # one experiment done, others not
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
            finished = sum(
                '"succeeded"' in p.read_text() or '"failed_criterion"' in p.read_text()
                for p in (out / "runs").glob("*/run.json")
            )
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stdout + stderr
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted" and run["exit_code"] == 130
    rows = _summary_rows((out / "report.md").read_text())
    assert len(rows) == len(EXPERIMENTS)
    verdicts = [r[-1] for r in rows]
    assert "not run" in verdicts and any(
        v in ("holds", "partly", "does not hold") for v in verdicts
    )
    assert (out / "report.html").is_file()
