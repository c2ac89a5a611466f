"""The contract every registered format passes: lossless round trips, relabeling, untouched input."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from format_helpers import (  # noqa: F401
    checksum, corrupt, dataset_path, make_dataset, raw_arrays, stored_actions, stored_column)

from s2i.episode import HIGH, LOW, Annotation
from s2i.errors import DataError, S2IError
from s2i.formats import MASK_HIGH, MASK_LOW, formats, get_format, open_dataset
from s2i.formats.base import NOT_SCORED, SCORE

FORMATS = sorted(formats())


def _equal(a: object, b: object) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=np.asarray(a).dtype.kind == "f")
    return a == b


def _assert_same_episode(e1, e2) -> None:
    assert e1.name == e2.name
    for field in ("actions", "eef_pos", "eef_quat", "gripper"):
        a, b = getattr(e1, field), getattr(e2, field)
        assert (a is None) == (b is None), field
        if a is not None:
            np.testing.assert_array_equal(a, b, err_msg=field)


def _relabeling(ep, seed: int = 0) -> Annotation:
    """Two segments, the second low quality, optimized: new actions and a kept mask."""
    t = ep.length
    rng = np.random.default_rng(seed)
    return Annotation(
        boundaries=np.array([0, t // 2, t]),
        quality=np.array([HIGH, LOW], np.int8),
        score=np.array([0.8, 0.25], np.float32),
        actions=np.clip(ep.actions + rng.normal(0, 0.1, ep.actions.shape), -1, 1),
        kept=np.arange(t) % 3 != 1,
    )


@pytest.mark.parametrize("fmt", FORMATS)
def test_detected_from_path(make_dataset, fmt):
    made = make_dataset(fmt)
    assert get_format(None, made.path).name == fmt


@pytest.mark.parametrize("fmt", FORMATS)
def test_noop_roundtrip_is_lossless(make_dataset, tmp_path, fmt):
    made = make_dataset(fmt)
    before = checksum(made.path)
    out = dataset_path(tmp_path, fmt, "out")
    with open_dataset(made.path, keys=made.keys) as src:
        episodes = list(src.episodes())
        anns = {e.name: Annotation.unlabeled(np.array([0, e.length // 2, e.length])) for e in episodes}
        get_format(fmt).write(src, out, anns, metadata={"run": "noop"})
    assert checksum(made.path) == before
    with open_dataset(out, keys=made.keys) as back:
        assert back.names == [e.name for e in episodes]
        for i, e in enumerate(episodes):
            _assert_same_episode(e, back.load(e.name))
            assert _equal(raw_arrays(fmt, made.path, i), raw_arrays(fmt, out, i))
            np.testing.assert_array_equal(stored_actions(fmt, out, i), stored_actions(fmt, made.path, i))
            ann = back.annotation(e.name)
            np.testing.assert_array_equal(ann.boundaries, anns[e.name].boundaries)
            np.testing.assert_array_equal(ann.quality, anns[e.name].quality)
            assert np.isnan(ann.score).all() and ann.actions is None


@pytest.mark.parametrize("fmt", FORMATS)
def test_unscored_segments_are_stored_without_nan(make_dataset, tmp_path, fmt):
    # NaN is the in-memory "not scored"; on disk it would turn a user's stats over the column NaN.
    made = make_dataset(fmt)
    out = dataset_path(tmp_path, fmt, "out")
    with open_dataset(made.path, keys=made.keys) as src:
        eps = list(src.episodes())
        scored = _relabeling(eps[1])
        anns = {eps[0].name: Annotation.unlabeled(np.array([0, 3, eps[0].length])), eps[1].name: scored}
        get_format(fmt).write(src, out, anns)
    with open_dataset(out, keys=made.keys) as back:
        assert np.isnan(back.annotation(eps[0].name).score).all()
        np.testing.assert_allclose(back.annotation(eps[1].name).score, scored.score)
    np.testing.assert_array_equal(stored_column(fmt, out, 0, SCORE), np.full(eps[0].length, NOT_SCORED))
    np.testing.assert_allclose(stored_column(fmt, out, 1, SCORE), scored.per_step(scored.score))
    third = stored_column(fmt, out, 2, SCORE)  # not annotated: absent, or the neutral value
    assert third is None or (third == NOT_SCORED).all()


@pytest.mark.parametrize("fmt", FORMATS)
def test_relabeling_replaces_actions_and_keeps_originals(make_dataset, tmp_path, fmt):
    made = make_dataset(fmt)
    before = checksum(made.path)
    out = dataset_path(tmp_path, fmt, "out")
    with open_dataset(made.path, keys=made.keys) as src:
        episodes = list(src.episodes())
        relabeled = episodes[1]
        anns = {relabeled.name: _relabeling(relabeled)}
        get_format(fmt).write(src, out, anns)
    assert checksum(made.path) == before
    ann = anns[relabeled.name]
    with open_dataset(out, keys=made.keys) as back:
        # Training code reads the relabeled actions ...
        stored = stored_actions(fmt, out, 1)
        np.testing.assert_allclose(stored, ann.actions.astype(stored.dtype), rtol=0, atol=0)
        # ... while s2i (and a later run) reads the originals.
        _assert_same_episode(relabeled, back.load(relabeled.name))
        got = back.annotation(relabeled.name)
        np.testing.assert_array_equal(got.boundaries, ann.boundaries)
        np.testing.assert_array_equal(got.quality, ann.quality)
        np.testing.assert_allclose(got.score, ann.score)
        np.testing.assert_array_equal(got.kept, ann.kept)
        np.testing.assert_allclose(got.actions, ann.actions.astype(stored.dtype))
        # Episodes without an annotation are unchanged.
        for i in (0, 2):
            assert back.annotation(episodes[i].name) is None
            np.testing.assert_array_equal(stored_actions(fmt, out, i), stored_actions(fmt, made.path, i))
            assert _equal(raw_arrays(fmt, made.path, i), raw_arrays(fmt, out, i))
        assert back.masks[MASK_LOW] == [relabeled.name] and back.masks[MASK_HIGH] == []


@pytest.mark.parametrize("fmt", FORMATS)
def test_rewriting_an_output_restores_original_actions(make_dataset, tmp_path, fmt):
    made = make_dataset(fmt)
    first, second = dataset_path(tmp_path, fmt, "out1"), dataset_path(tmp_path, fmt, "out2")
    with open_dataset(made.path, keys=made.keys) as src:
        ep = src.load(src.names[0])
        get_format(fmt).write(src, first, {ep.name: _relabeling(ep)})
    with open_dataset(first, keys=made.keys) as src:
        get_format(fmt).write(src, second, {ep.name: Annotation.unlabeled(np.array([0, ep.length]))})
    np.testing.assert_array_equal(stored_actions(fmt, second, 0), stored_actions(fmt, made.path, 0))


@pytest.mark.parametrize("fmt", FORMATS)
def test_annotation_of_wrong_length_is_refused(make_dataset, tmp_path, fmt):
    made = make_dataset(fmt)
    with open_dataset(made.path, keys=made.keys) as src:
        name = src.names[0]
        bad = Annotation.unlabeled(np.array([0, src.load(name).length + 4]))
        with pytest.raises(DataError, match="steps"):
            get_format(fmt).write(src, dataset_path(tmp_path, fmt, "out"), {name: bad})
    assert not dataset_path(tmp_path, fmt, "out").exists()  # nothing half-written is left


@pytest.mark.parametrize("fmt", FORMATS)
def test_missing_key_names_the_key(make_dataset, fmt):
    made = make_dataset(fmt)
    keys = replace(made.keys, eef_pos="no_such_key")
    with pytest.raises(S2IError, match="no_such_key"):
        with open_dataset(made.path, keys=keys) as src:
            list(src.episodes())


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("kind", ["ragged", "version"])
def test_bad_input_gets_a_clear_error(make_dataset, fmt, kind):
    made = make_dataset(fmt)
    pattern = corrupt(fmt, made.path, kind)
    with pytest.raises(S2IError, match=pattern):
        with open_dataset(made.path, format=fmt, keys=made.keys) as src:
            list(src.episodes())


def test_unknown_path_is_refused(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(S2IError, match="not a dataset of a known format"):
        open_dataset(tmp_path / "empty")
