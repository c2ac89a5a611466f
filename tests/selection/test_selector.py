"""The estimator's contract: fit / score / predict / embed / save / load, and its input errors."""

from __future__ import annotations

import numpy as np
import pytest

from s2i.episode import HIGH, LOW
from s2i.errors import ConfigError, DataError, S2IError
from s2i.segmentation import segments_of
from s2i.selection import SegmentSelector

from selection_data import expert_segments, image_episode, tiny_config


@pytest.fixture(scope="module")
def fitted() -> SegmentSelector:
    return SegmentSelector(tiny_config()).fit(expert_segments())


def test_fit_outputs_shapes_and_labels(fitted: SegmentSelector) -> None:
    segs = expert_segments(seed=5)
    cfg = fitted.config
    z = fitted.embed(segs)
    assert z.shape == (len(segs), cfg.embedding_dim) and z.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(z, axis=1), 1.0, atol=1e-5)
    scores = fitted.score(segs)
    assert scores.shape == (len(segs),) and ((scores >= 0) & (scores <= 1)).all()
    labels = fitted.predict(segs)
    assert labels.dtype == np.int8
    np.testing.assert_array_equal(labels, np.where(scores >= cfg.delta_c, HIGH, LOW))
    kinds = fitted.labeled_kinds_
    n_exp = len(expert_segments())
    assert fitted.labeled_embeddings_.shape == (len(kinds), cfg.embedding_dim)
    assert (kinds == "expert").sum() == n_exp
    # 24 + 24 per demo, 2 demos.
    assert (kinds == "positive").sum() == 48 and (kinds == "negative").sum() == 48


def test_deterministic(fitted: SegmentSelector) -> None:
    again = SegmentSelector(tiny_config()).fit(expert_segments())
    np.testing.assert_array_equal(again.labeled_embeddings_, fitted.labeled_embeddings_)
    segs = expert_segments(seed=3)
    np.testing.assert_array_equal(again.score(segs), fitted.score(segs))


def test_fit_does_not_depend_on_the_callers_thread_count(fitted: SegmentSelector) -> None:
    """The encoder trains on ``train_threads`` threads, whatever torch was set to; then restored."""
    import torch

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1 if fitted.config.train_threads != 1 else 3)
        other = SegmentSelector(tiny_config()).fit(expert_segments())
        assert torch.get_num_threads() == (1 if fitted.config.train_threads != 1 else 3)
    finally:
        torch.set_num_threads(before)
    np.testing.assert_array_equal(other.labeled_embeddings_, fitted.labeled_embeddings_)


def test_save_load_round_trip(fitted: SegmentSelector, tmp_path) -> None:
    path = fitted.save(tmp_path / "sel.pt")
    loaded = SegmentSelector.load(path)
    assert loaded.config == fitted.config
    segs = expert_segments(seed=7)
    np.testing.assert_array_equal(loaded.embed(segs), fitted.embed(segs))
    np.testing.assert_array_equal(loaded.predict(segs), fitted.predict(segs))
    np.testing.assert_array_equal(loaded.labeled_kinds_, fitted.labeled_kinds_)
    SegmentSelector.load(path, config=tiny_config())  # same options: accepted
    with pytest.raises(ConfigError, match="k: 8 != 16|k: 16 != 8"):
        SegmentSelector.load(path, config=tiny_config(k=16))


def test_load_rejects_foreign_file(tmp_path) -> None:
    bad = tmp_path / "x.pt"
    bad.write_bytes(b"not a model")
    with pytest.raises(ConfigError, match="not an s2i selection model"):
        SegmentSelector.load(bad)
    with pytest.raises(DataError, match="does not exist"):
        SegmentSelector.load(tmp_path / "missing.pt")


def test_bad_input_messages() -> None:
    with pytest.raises(DataError, match="no expert segments"):
        SegmentSelector(tiny_config()).fit([])
    with pytest.raises(DataError, match="Segment objects"):
        SegmentSelector(tiny_config()).fit([np.zeros((5, 3))])
    ep = image_episode()
    segs = segments_of(ep, np.array([0, 15, 30]))
    with pytest.raises(DataError, match="no image key.*wrist_image"):
        SegmentSelector(tiny_config(image_keys=("wrist_image",))).fit(segs)
    with pytest.raises(S2IError, match="not fitted"):
        SegmentSelector(tiny_config()).score(segs)


def test_image_dataset_fit(tmp_path) -> None:
    eps = [image_episode(f"img{i}", seed=i) for i in range(2)]
    segs = [s for ep in eps for s in segments_of(ep, np.array([0, 15, 30]))]
    k = [[40.0, 0, 24], [0, 40.0, 24], [0, 0, 1]]
    pose = np.eye(4)
    pose[:3, 3] = [0, 0, 0.5]  # camera 0.5 below the path, looking up (+z)
    cfg = tiny_config(image_keys=("agentview_image",),
                      camera_calibration={"agentview_image": {"K": k, "camera_pose": pose}})
    sel = SegmentSelector(cfg).fit(segs)
    kinds = sel.labeled_kinds_
    assert (kinds == "negative").sum() == 48
    assert sel.predict(segs).shape == (len(segs),)
    loaded = SegmentSelector.load(sel.save(tmp_path / "img.pt"))
    np.testing.assert_array_equal(loaded.score(segs), sel.score(segs))


def test_context_window_by_hand() -> None:
    from s2i.episode import Episode, Segment
    from s2i.selection.selector import context_window

    ep = Episode(name="d", actions=np.zeros((60, 7)), eef_pos=np.zeros((60, 3)))
    last = Segment(ep, 52, 60, 3)  # an 8-step retreat: judged on the 15 steps that end the demo
    w = context_window(last, 15)
    assert (w.start, w.stop, w.index) == (45, 60, 3)
    first = Segment(ep, 0, 6, 0)  # a short opening piece: the 15 steps that begin the demo
    assert (context_window(first, 15).start, context_window(first, 15).stop) == (0, 15)
    long_ = Segment(ep, 10, 40, 1)
    assert context_window(long_, 15) is long_ and context_window(last, 0) is last
    short_ep = Episode(name="s", actions=np.zeros((9, 7)), eef_pos=np.zeros((9, 3)))
    w = context_window(Segment(short_ep, 4, 9, 1), 15)  # the episode is shorter than the window
    assert (w.start, w.stop) == (0, 9)


def test_short_segment_is_scored_as_its_context_window() -> None:
    from s2i.episode import Segment

    sel = SegmentSelector(tiny_config(context_length=15)).fit(expert_segments())
    ep = expert_segments(seed=7)[0].episode
    short, window = Segment(ep, ep.length - 6, ep.length, 4), Segment(ep, ep.length - 15, ep.length, 4)
    np.testing.assert_allclose(sel.score([short]), sel.score([window]))
    plain = SegmentSelector(tiny_config()).fit(expert_segments())
    assert not np.allclose(plain.embed([short]), plain.embed([window]))
