"""Every claim the report quotes is verbatim in the paper's text (up to line breaks), so a quote
cannot drift from the paper; and the check itself notices a changed word."""

from __future__ import annotations

import pytest

from nullspace_balance.report.experiments import EXPERIMENTS, Quote, normalise_whitespace

QUOTES = [(e.name, i, q) for e in EXPERIMENTS for i, q in enumerate(e.quotes)]


@pytest.mark.parametrize(("name", "index", "quote"), QUOTES, ids=[f"{n}-{i}" for n, i, _ in QUOTES])
def test_the_quote_is_in_the_paper(paper_text: str, name: str, index: int, quote: Quote) -> None:
    assert quote.missing_from(paper_text) == []
    assert quote.where  # a section or figure


def test_every_experiment_quotes_the_paper() -> None:
    assert all(e.quotes for e in EXPERIMENTS)


def test_a_changed_word_or_a_made_up_sentence_is_noticed(paper_text: str) -> None:
    real = EXPERIMENTS[1].quotes[1]
    first = real.fragments[0]
    drifted = Quote(real.where, (first.replace("stabilize", "stabilise"),))
    assert drifted.missing_from(paper_text) == list(drifted.fragments)
    invented = Quote("sec. 9", (first, "The pendulum never fell in 1000 trials."))
    assert invented.missing_from(paper_text) == ["The pendulum never fell in 1000 trials."]


def test_line_and_page_breaks_do_not_count() -> None:
    paper = "This can\n\nonly be justified by a proper\n excitation."
    assert (
        Quote("x", ("This can only be justified by a proper excitation.",)).missing_from(paper)
        == []
    )
    assert normalise_whitespace(" a\t\nb  ") == "a b"
