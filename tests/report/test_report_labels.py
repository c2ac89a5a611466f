"""The report shows what a person's labels did: their segments marked, the counts in the summary."""

from __future__ import annotations

import pytest

pytest.importorskip("matplotlib")


def _demos(source):
    segs = [{"start": 0, "stop": 10, "quality": 1, "score": 0.9}, {"start": 10, "stop": 30, "quality": 0, "score": 0.2}]
    if source:
        segs[1]["source"], segs[0]["source"] = "user", "vote"
    return [{"name": "demo_0", "length": 30, "segments": segs}]


def test_the_timeline_marks_labeled_segments():
    from s2i.report.figures import timeline

    plain, marked = timeline(_demos(False)), timeline(_demos(True))
    assert plain[:8] == marked[:8] == b"\x89PNG\r\n\x1a\n" and plain != marked


def test_the_summary_counts_the_labels():
    from s2i.report.html import summary_section

    labels = {"entries": 3, "labeled_segments": 4, "vote_overruled": 2, "unlabeled_votes_changed": 5}
    text = summary_section({"counts": {}, "labels": labels})
    for row, value in (("segments labeled by you", 4), ("where you overruled the vote", 2),
                       ("other votes changed since the labeled run", 5)):
        assert row in text and f"<td>{value}</td>" in text.split(row, 1)[1][:60]
    assert "labeled by you" not in summary_section({"counts": {}})
