"""NPZ folder specifics: compression, masks and extra files carry over."""

from __future__ import annotations

import json
import zipfile

import numpy as np
from format_helpers import make_dataset  # noqa: F401

from s2i.episode import HIGH, Annotation
from s2i.formats import get_format, open_dataset


def test_masks_merge_and_files_carry_over(make_dataset, tmp_path):
    made = make_dataset("npz", masks={"better": ["episode_0"]}, compressed=True)
    out = tmp_path / "out"
    with open_dataset(made.path, keys=made.keys) as src:
        assert src.masks == {"better": ["episode_0"]}
        t = src.load("episode_2").length
        ann = Annotation(np.array([0, t]), np.array([HIGH], np.int8), np.array([0.9], np.float32))
        get_format("npz").write(src, out, {"episode_2": ann}, metadata={"k": 1})
    masks = json.loads((out / "masks.json").read_text())
    assert masks == {"better": ["episode_0"], "s2i_high": ["episode_2"], "s2i_low": []}
    assert (out / "README.txt").read_text() == (made.path / "README.txt").read_text()
    assert json.loads((out / "s2i.json").read_text()) == {"k": 1}
    with zipfile.ZipFile(out / "episode_2.npz") as zf:  # rewritten archives stay compressed
        assert zf.infolist()[0].compress_type == zipfile.ZIP_DEFLATED
    with np.load(out / "episode_2.npz") as z:
        assert int(z["episode_id"]) == 2  # non-per-step arrays pass through
        assert z["s2i_boundaries"].tolist() == [0, t]
    assert (out / "episode_0.npz").read_bytes() == (made.path / "episode_0.npz").read_bytes()
