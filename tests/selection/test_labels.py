"""A person's labels: the majority-inside rule, a bad file refused by entry, and labels as
evidence for the vote (hand-made segments and tiny synthetic demos)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from s2i.episode import HIGH, LOW, Segment
from s2i.errors import DataError
from s2i.selection.labels import (
    NO_LABEL,
    Label,
    check_labels,
    labels_json,
    parse_labels,
    read_labels,
    segment_labels,
)


def _lab(start, end, q=HIGH, demo="d"):
    return Label(demo, start, end, q)


def test_a_label_marks_the_segments_it_holds_more_than_half_of():
    b = np.array([0, 10, 20, 30, 41])
    # [5, 16): half of segment 0 (a tie is not a majority), 6 of segment 1's 10 steps
    np.testing.assert_array_equal(segment_labels(b, [_lab(5, 16)]), [NO_LABEL, HIGH, NO_LABEL, NO_LABEL])
    # one entry over several segments, another quality elsewhere
    np.testing.assert_array_equal(segment_labels(b, [_lab(0, 21, LOW), _lab(30, 41)]), [LOW, LOW, NO_LABEL, HIGH])
    # two overlapping entries of one quality count a step once: [12, 16) covers 4 steps, not 4 + 2
    np.testing.assert_array_equal(segment_labels(b, [_lab(12, 16), _lab(14, 16)]), [NO_LABEL] * 4)
    np.testing.assert_array_equal(segment_labels(b, [_lab(10, 14), _lab(13, 17)]), [NO_LABEL, HIGH, NO_LABEL, NO_LABEL])
    # an entry past the last boundary (checked elsewhere) does not break the count
    # (segment 3 has 11 steps: 5 inside is no majority, 6 is)
    np.testing.assert_array_equal(segment_labels(b, [_lab(36, 60, LOW)]), [NO_LABEL, NO_LABEL, NO_LABEL, NO_LABEL])
    np.testing.assert_array_equal(segment_labels(b, [_lab(35, 60, LOW)]), [NO_LABEL, NO_LABEL, NO_LABEL, LOW])
    assert segment_labels(b, []).tolist() == [NO_LABEL] * 4
    assert segment_labels(b, [_lab(0, 5)]).dtype == np.int8
    # boundaries as floats (read from JSON, say) give the same labels
    np.testing.assert_array_equal(segment_labels(b.astype(float), [_lab(5, 16)]), [NO_LABEL, HIGH, NO_LABEL, NO_LABEL])


def test_the_rule_matches_a_plain_loop():
    rng = np.random.default_rng(0)
    for _ in range(200):
        b = np.unique(np.concatenate([[0, 60], rng.integers(1, 60, 5)]))
        q = HIGH if rng.random() < 0.5 else LOW
        labs = [_lab(int(s), int(s + rng.integers(1, 30)), q) for s in rng.integers(0, 55, 3)]
        want = []
        for a, z in zip(b[:-1], b[1:]):
            inside = sum(any(lab.start <= t < lab.end for lab in labs) for t in range(a, z))
            want.append(q if 2 * inside > z - a else NO_LABEL)
        assert segment_labels(b, labs).tolist() == want


@pytest.mark.parametrize("data, message", [
    ({"labels": [{"demo": "d", "start": 0, "end": 5, "quality": "good"}]}, r"labels\[0\]: quality must be 'high' or 'low'"),
    ({"labels": [{"demo": "d", "start": 5, "end": 5, "quality": "low"}]}, r"labels\[0\]: end \(5\) must be after start"),
    ({"labels": [{"demo": "d", "start": -1, "end": 5, "quality": "low"}]}, r"labels\[0\]: start must be a step index"),
    ({"labels": [{"demo": "d", "start": 0, "end": 5}]}, r"labels\[0\] must have exactly the keys"),
    ({"labels": [{"demo": "", "start": 0, "end": 5, "quality": "low"}]}, r"labels\[0\]: demo must be a demo name"),
    ({"labels": [{"demo": "d", "start": 2.5, "end": 5, "quality": "low"}]}, r"labels\[0\]: start must be a step index"),
    ({"labels": [{"demo": "d", "start": 0, "end": True, "quality": "low"}]}, r"labels\[0\]: end must be a step index"),
    ({"labels": {"demo": "d"}}, r'a labels file is \{"labels": \[\{"demo": \.\.\., "start": \.\.\., "end": \.\.\., '
                                r'"quality": "high" \| "low"\}, \.\.\.\]\}'),
    # neighbours in the file are compared too, whichever of the two starts first
    ({"labels": [{"demo": "d", "start": 10, "end": 20, "quality": "high"},
                 {"demo": "d", "start": 5, "end": 11, "quality": "low"}]},
     r"f.json: labels\[0\] and labels\[1\] contradict each other: steps \[10, 11\) of d are both high and "
     "low; remove or narrow one of them"),
    ({"labels": [{"demo": "d", "start": 0, "end": 10, "quality": "low"},
                 {"demo": "e", "start": 0, "end": 10, "quality": "high"},
                 {"demo": "d", "start": 9, "end": 20, "quality": "high"}]},
     r"labels\[0\] and labels\[2\] contradict each other: steps \[9, 10\) of d"),
])
def test_a_bad_entry_is_refused_by_name(data, message):
    with pytest.raises(DataError, match=message):
        parse_labels(data, "f.json")


def test_labels_that_touch_without_overlap_or_agree_are_accepted(tmp_path):
    data = {"labels": [{"demo": "d", "start": 0, "end": 10, "quality": "low"},
                       {"demo": "d", "start": 10, "end": 20, "quality": "high"},
                       {"demo": "d", "start": 15, "end": 25, "quality": "high"},
                       {"demo": "d", "start": 30, "end": 40, "quality": "high"},
                       {"demo": "d", "start": 25, "end": 30, "quality": "low"}]}
    (tmp_path / "l.json").write_text(json.dumps(data))
    labels = read_labels(tmp_path / "l.json")
    assert labels == [Label("d", 0, 10, LOW), Label("d", 10, 20, HIGH), Label("d", 15, 25, HIGH),
                      Label("d", 30, 40, HIGH), Label("d", 25, 30, LOW)]
    # the file s2i writes reads back as the same labels
    assert json.loads(labels_json(labels)) == data
    (tmp_path / "w.json").write_text(labels_json(labels))
    assert read_labels(tmp_path / "w.json") == labels
    # an error found while parsing names the file
    (tmp_path / "c.json").write_text(json.dumps({"labels": data["labels"] + [data["labels"][0] | {"quality": "high"}]}))
    with pytest.raises(DataError, match=r"^.*c\.json: labels\[0\] and labels\[5\] contradict"):
        read_labels(tmp_path / "c.json")
    with pytest.raises(DataError, match=r"cannot read labels file .*: \[Errno 21\]"):
        read_labels(tmp_path)  # a folder
    (tmp_path / "bad.json").write_text("{labels: ")
    with pytest.raises(DataError, match="is not JSON"):
        read_labels(tmp_path / "bad.json")
    with pytest.raises(DataError, match="does not exist"):
        read_labels(tmp_path / "none.json")


def test_a_label_of_a_demo_not_run_or_past_its_end_is_refused_by_name():
    lengths = {"demo_0": 50, "demo_1": 30}
    check_labels([_lab(0, 50, demo="demo_0"), _lab(0, 30, LOW, demo="demo_1")], lengths, "l.json")  # fits exactly
    with pytest.raises(DataError, match=r"l.json: labels\[1\] names demo 'demo_2', which this run does not process "
                       r"\(a demo of MIXED, inside --demos if given\)"):
        check_labels([_lab(0, 5, demo="demo_0"), _lab(0, 5, demo="demo_2")], lengths, "l.json")
    with pytest.raises(DataError, match=r"l.json: labels\[0\] ends at step 31, past the end of demo_1 \(30 steps\)"):
        check_labels([_lab(0, 31, demo="demo_1")], lengths, "l.json")


def _styled_segments(n_demos: int, seed: int) -> list[Segment]:
    """Segments of demos whose every move sways and detours: one consistent habit the expert
    demos never show, which the vote calls low until a person says otherwise."""
    from s2i.segmentation import segment_episode, segments_of
    from s2i_eval.testing.demos import make_demo

    rng = np.random.default_rng(seed)
    segs: list[Segment] = []
    for i in range(n_demos):
        ep = make_demo("lift", rng, f"styled_{i}", errors=("wobble", "detour"), error_rate=1.0).episode
        segs += segments_of(ep, segment_episode(ep))
    return segs


def _noisy(seg: Segment, rng: np.random.Generator) -> Segment:
    from dataclasses import replace

    ep = replace(seg.episode, eef_pos=seg.episode.eef_pos + rng.normal(scale=0.0003, size=seg.episode.eef_pos.shape))
    return Segment(ep, seg.start, seg.stop, seg.index)


def test_a_labeled_high_segment_lifts_the_vote_on_segments_like_it():
    pytest.importorskip("torch")
    from selection_data import expert_segments, tiny_config
    from s2i.selection import SegmentSelector

    experts = expert_segments(n_demos=2, seed=0)
    labeled = _styled_segments(n_demos=2, seed=5)
    # the same operator again: the labeled motions with the sensor noise drawn anew
    rng = np.random.default_rng(9)
    judged = [_noisy(s, rng) for s in labeled]
    cfg = tiny_config(label_views=24, smoothness_weight=0.0)
    before = SegmentSelector(cfg).fit(experts).score(judged)
    after = SegmentSelector(cfg).fit(experts, labeled=[(s, HIGH) for s in labeled]).score(judged)
    assert after.mean() > before.mean() + 0.2, (before.mean(), after.mean())
    # the same segments labeled low pull the vote on their likes down
    low = SegmentSelector(cfg).fit(experts, labeled=[(s, LOW) for s in labeled]).score(judged)
    assert low.mean() <= before.mean() + 1e-9
    with pytest.raises(DataError, match="HIGH"):
        SegmentSelector(cfg).fit(experts, labeled=[(labeled[0], 3)])


def test_without_labels_the_fit_is_unchanged():
    pytest.importorskip("torch")
    from selection_data import expert_segments, tiny_config
    from s2i.selection import SegmentSelector

    experts = expert_segments(n_demos=2, seed=0)
    cfg = tiny_config()
    a, b = SegmentSelector(cfg).fit(experts), SegmentSelector(cfg).fit(experts, labeled=[])
    np.testing.assert_array_equal(a.labeled_embeddings_, b.labeled_embeddings_)


def test_each_label_joins_the_labeled_set_with_its_views_within_the_experts_budget():
    pytest.importorskip("torch")
    from selection_data import expert_segments, tiny_config
    from s2i.selection import SegmentSelector

    experts = expert_segments(n_demos=2, seed=0)
    labeled = _styled_segments(n_demos=2, seed=5)
    cfg = tiny_config(label_views=12, smoothness_weight=0.0)
    n = len(SegmentSelector(cfg).fit(experts).labeled_kinds_)
    voted = SegmentSelector(cfg).fit(experts, labeled=[(s, HIGH) for s in labeled])
    # after the experts' samples: each labeled segment and its views, with the label's kind
    added = voted.labeled_kinds_[n:]
    assert len(voted.labeled_kinds_) == len(voted.labeled_embeddings_)
    assert len(added) == len(labeled) * (1 + 12)
    assert set(added) == {"user_high", "user_high_view"} and (added == "user_high").sum() == len(labeled)
    # many views asked: all labels' views together stay within the experts' augmentations
    capped = SegmentSelector(replace(cfg, label_views=200)).fit(experts, labeled=[(s, LOW) for s in labeled])
    added = capped.labeled_kinds_[n:]
    assert set(added) == {"user_low", "user_low_view"}
    views = (added == "user_low_view").sum()
    assert views == len(labeled) * (n // len(labeled)) and 0 < n - views < len(labeled)
