"""Pinned annotations: the small JSON file a grid keeps instead of the annotated dataset copy."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from s2i.errors import DataError
from s2i_eval.bench.annotation import _read_annotated, annotations_of, pin


def _scored_annotation(mixed_h5: Path, out: Path) -> Path:
    """An annotated copy of ``mixed_h5`` whose scores are float32 draws without a short decimal
    form, one of them NaN (a segment not scored), boundaries of unequal segments."""
    from s2i.episode import HIGH, LOW
    from s2i.formats import get_format, open_dataset
    from s2i.pipeline import RunConfig, annotate_episode

    rng = np.random.default_rng(2)
    cfg = RunConfig(optimize="low")
    anns = {}
    with open_dataset(mixed_h5) as reader:
        for i, name in enumerate(reader.names):
            ep = reader.load(name)
            b = np.array([0, 3, 11, 12, ep.length], dtype=np.int64)
            q = np.array([HIGH, LOW, LOW, HIGH][: len(b) - 1], dtype=np.int8)
            ann, _ = annotate_episode(ep, cfg, "relative", boundaries=b, quality=q)
            score = rng.random(len(b) - 1).astype(np.float32)
            if i == 1:
                score[2] = np.nan
            anns[name] = replace(ann, score=score)
        get_format("robomimic").write(reader, out, anns, {"config": cfg.to_dict(), "action_type": "relative",
                                                          "labels": [{"demo": "demo_0", "start": 0, "end": 3,
                                                                      "quality": "high"}]})
    return out


def test_a_pinned_annotation_reads_back_bit_for_bit(mixed_h5: Path, tmp_path: Path) -> None:
    made = _scored_annotation(mixed_h5, tmp_path / "annotated.hdf5")
    pinned = pin(made, tmp_path / "s2i_annotation.json")
    a, meta_a = _read_annotated(made)
    b, meta_b = _read_annotated(pinned)
    assert meta_a == meta_b and list(a) == list(b)
    for n in a:
        assert b[n].boundaries.dtype == np.int64 and b[n].quality.dtype == np.int8 and b[n].score.dtype == np.float32
        assert a[n].boundaries.tobytes() == b[n].boundaries.tobytes()
        assert a[n].quality.tobytes() == b[n].quality.tobytes()
        assert a[n].score.tobytes() == b[n].score.tobytes()  # NaN included
    assert json.loads(pinned.read_text())["demos"][list(a)[1]]["score"][2] is None
    # the methods read the same settings from either
    assert annotations_of(made)[1:] == annotations_of(pinned)[1:]


def test_a_damaged_pinned_annotation_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "s2i_annotation.json"
    bad.write_text('{"s2i": {}, "demos": {"demo_0": {"boundaries": [0, 5]}}}')
    with pytest.raises(DataError, match="not a pinned S2I annotation"):
        annotations_of(bad)
