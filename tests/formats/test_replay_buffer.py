"""The zarr output is a Diffusion Policy replay buffer (zarr v2) that reads back episode by episode."""

from __future__ import annotations

import json

import numpy as np
import pytest
from format_helpers import make_dataset  # noqa: F401

from s2i.episode import HIGH, LOW, Annotation
from s2i.formats import get_format, open_dataset
from s2i_eval.testing.datasets import synthetic_episodes

zarr = pytest.importorskip("zarr")


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_output_is_a_v2_replay_buffer(make_dataset, tmp_path, zarr_format):
    made = make_dataset("zarr", episodes=synthetic_episodes(image_size=8), zarr_format=zarr_format)
    out = tmp_path / "out.zarr"
    with open_dataset(made.path, keys=made.keys) as src:
        ep = src.load("episode_1")
        t = ep.length
        ann = Annotation(boundaries=np.array([0, 5, t]), quality=np.array([HIGH, LOW], np.int8),
                         score=np.array([0.7, 0.2], np.float32), actions=ep.actions[::-1].copy(),
                         kept=np.arange(t) > 2)
        get_format("zarr").write(src, out, {"episode_1": ann}, metadata={"seed": 3})
    # The layout Diffusion Policy's ReplayBuffer (zarr 2) opens: .zgroup, data/*, meta/episode_ends.
    assert json.loads((out / ".zgroup").read_text())["zarr_format"] == 2
    root = zarr.open(str(out), mode="r")
    ends = root["meta"]["episode_ends"][:]
    assert ends.tolist() == np.cumsum([len(e["actions"]) for e in made.episodes]).tolist()
    for key, arr in root["data"].arrays():
        assert arr.shape[0] == ends[-1], key
        assert arr.metadata.zarr_format == 2
    assert {"action", "actions_original", "agentview_image", "s2i_kept", "s2i_quality"} <= set(root["data"].keys())
    assert root.attrs["s2i"] == {"seed": 3}
    # Episode by episode, as a sampler slices it.
    starts = np.concatenate([[0], ends[:-1]])
    for i, (s, e) in enumerate(zip(starts, ends)):
        truth = made.episodes[i]
        np.testing.assert_array_equal(root["data/actions_original"][s:e], truth["actions"])
        np.testing.assert_array_equal(root["data/agentview_image"][s:e], truth["agentview_image"])
        want = ann.actions.astype(np.float32) if i == 1 else truth["actions"]
        np.testing.assert_array_equal(root["data/action"][s:e], want)
    seg = root["data/s2i_segment_index"]
    assert (seg[starts[0]:ends[0]] == -1).all() and seg[starts[1]:ends[1]].tolist() == [0] * 5 + [1] * (t - 5)


def test_v2_input_arrays_keep_chunks_and_codecs(make_dataset, tmp_path):
    made = make_dataset("zarr", zarr_format=2, chunk_rows=4)
    out = tmp_path / "out.zarr"
    with open_dataset(made.path, keys=made.keys) as src:
        get_format("zarr").write(src, out, {})
    a, b = zarr.open_group(str(made.path), mode="r"), zarr.open_group(str(out), mode="r")
    for key in ("object", "robot0_eef_pos", "action"):
        assert b["data"][key].chunks == a["data"][key].chunks
        assert b["data"][key].compressors == a["data"][key].compressors
