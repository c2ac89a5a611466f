"""Self-training (SelectionConfig.self_training): confident unlabeled segments join D*_s for a second fit."""

from dataclasses import replace

import numpy as np
import pytest

from s2i.errors import ConfigError
from s2i.selection import SegmentSelector
from s2i.selection.selector import round_two_checkpoint

from selection_data import expert_segments, tiny_config


def _demos(segments) -> list[list]:
    """Segments grouped by their episode, in order: the shape ``fit(unlabeled=...)`` takes."""
    out: dict[int, list] = {}
    for s in segments:
        out.setdefault(id(s.episode), []).append(s)
    return list(out.values())


def test_needs_the_unlabeled_segments() -> None:
    with pytest.raises(ConfigError, match="unlabeled"):
        SegmentSelector(tiny_config(self_training=0.9)).fit(expert_segments())


@pytest.mark.parametrize("bad", [0.0, 1.5, True, "0.9", float("nan")])
def test_threshold_is_validated(bad) -> None:
    with pytest.raises(ConfigError, match="self_training"):
        tiny_config(self_training=bad)


def test_nothing_chosen_keeps_the_experts_fit() -> None:
    experts, queries = expert_segments(), expert_segments(seed=5)
    plain = SegmentSelector(tiny_config()).fit(experts)
    selftrained = SegmentSelector(tiny_config(self_training=0.9)).fit(experts, unlabeled=[])
    assert selftrained.references_ == 0 and plain.references_ == 0
    np.testing.assert_array_equal(selftrained.labeled_embeddings_, plain.labeled_embeddings_)
    np.testing.assert_array_equal(selftrained.score(queries), plain.score(queries))


def test_references_are_the_first_fits_confident_segments_in_round_robin_pseudo_demos() -> None:
    experts = expert_segments()  # 2 expert demos
    unlabeled = _demos(expert_segments(n_demos=5, seed=7))
    cfg = tiny_config()
    first = SegmentSelector(cfg).fit(experts)
    scores = [first.score(d) for d in unlabeled]
    # A threshold that takes some segments of at least three demos and leaves others out.
    tau = float(np.quantile(np.concatenate(scores), 0.3))
    donors = sum(bool((s >= tau).any()) for s in scores)
    chosen = sum(int((s >= tau).sum()) for s in scores)
    assert donors >= 3 and 0 < chosen < sum(len(d) for d in unlabeled)

    second = SegmentSelector(replace(cfg, self_training=tau)).fit(experts, unlabeled=iter(unlabeled))
    assert second.references_ == chosen
    kinds = second.labeled_kinds_
    assert (kinds == "expert").sum() == len(experts) + chosen
    # However many demos gave references, they form as many pseudo demos as there are experts (2),
    # each with one demo's augmentation budget.
    assert (kinds == "positive").sum() == 4 * cfg.n_positive_per_demo
    assert (kinds == "negative").sum() == 4 * cfg.n_negative_per_demo
    # The frame and the roughness reference stay the experts'.
    assert second.frame_.to_dict() == first.frame_.to_dict()
    assert second.roughness_.to_dict() == first.roughness_.to_dict()


def test_a_reference_counts_as_an_expert_segment() -> None:
    """Round 2 equals a plain fit whose expert set holds the references, grouped into pseudo demos."""
    experts = expert_segments(n_demos=1)
    unlabeled = _demos(expert_segments(n_demos=2, seed=7))
    cfg = tiny_config()
    tau = 1e-12  # every segment with a positive score
    first = SegmentSelector(cfg).fit(experts)
    chosen = [s for d in unlabeled for s, x in zip(d, first.score(d)) if x >= tau]
    assert chosen
    second = SegmentSelector(replace(cfg, self_training=tau)).fit(experts, unlabeled=unlabeled)
    # With one expert demo every reference falls into one pseudo demo: the same as fitting on two
    # demos, the expert's and one holding the references, with the experts' frame.
    from s2i.selection.augment import augment
    from s2i.selection.render import SegmentRenderer
    from s2i.selection.selector import segment_path

    both = experts + chosen
    demo_of = np.array([0] * len(experts) + [1] * len(chosen))
    ref = SegmentSelector(cfg)
    ref.frame_ = first.frame_
    samples = augment([segment_path(s) for s in both], demo_of, cfg, ref.frame_, np.random.default_rng(cfg.seed))
    ref._learn(samples, both, SegmentRenderer(cfg, ref.frame_))
    np.testing.assert_array_equal(second.labeled_embeddings_, ref.labeled_embeddings_)


def test_references_survive_save_and_load(tmp_path) -> None:
    experts = expert_segments()
    sel = SegmentSelector(tiny_config(self_training=0.5)).fit(experts, unlabeled=_demos(expert_segments(seed=3)))
    back = SegmentSelector.load(sel.save(tmp_path / "m.pt"))
    assert back.references_ == sel.references_ and back.config.self_training == 0.5


def test_second_fit_resumes_from_its_own_checkpoint(tmp_path) -> None:
    experts, unlabeled = expert_segments(), _demos(expert_segments(seed=3))
    state = tmp_path / "model.training.pt"
    cfg = tiny_config(self_training=0.5)
    a = SegmentSelector(cfg).fit(experts, checkpoint=state, unlabeled=unlabeled)
    assert state.exists() and round_two_checkpoint(state) == tmp_path / "model.training.round2.pt"
    assert round_two_checkpoint(state).exists()
    # A rerun finds both fits finished and gives the same model.
    b = SegmentSelector(cfg).fit(experts, checkpoint=state, unlabeled=unlabeled)
    np.testing.assert_array_equal(a.labeled_embeddings_, b.labeled_embeddings_)


def test_a_kept_reference_holds_only_its_own_steps() -> None:
    from s2i.episode import Segment
    from s2i.selection.selector import _window_copy, segment_path

    from selection_data import image_episode

    ep = image_episode(t=30)
    seg = Segment(ep, 7, 19, index=2)
    copy = _window_copy(seg)
    assert copy.episode.length == 12 and copy.index == 2 and copy.episode.name == ep.name
    np.testing.assert_array_equal(segment_path(copy), segment_path(seg))
    for t in (0, -1):
        np.testing.assert_array_equal(copy.image("agentview_image", t), seg.image("agentview_image", t))
    assert not np.shares_memory(copy.episode.eef_pos, ep.eef_pos)
