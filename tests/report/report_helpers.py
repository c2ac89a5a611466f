"""A run folder that follows the contract of ``s2i run`` (summary.json, representations.npz, output)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from s2i.episode import HIGH, LOW, Annotation
from s2i.formats import get_format, open_dataset
from s2i_eval.testing import datasets as synthetic

MASKS = {"better": ["demo_0", "demo_1"], "okay": ["demo_2", "demo_3"], "worse": ["demo_4", "demo_5"]}


def _annotation(ep, i: int) -> Annotation:
    """Three segments; worse demos get more low segments, optimized to every other step."""
    t = ep.length
    b = np.array([0, t // 3, 2 * t // 3, t])
    quality = np.array([HIGH, LOW if i >= 2 else HIGH, LOW if i >= 4 else HIGH], np.int8)
    score = np.where(quality == HIGH, 0.8 - 0.05 * i, 0.3 - 0.03 * i).astype(np.float32)
    kept = np.ones(t, bool)
    for s, e, q in zip(b[:-1], b[1:], quality):
        if q == LOW:
            kept[s + 1 : e - 1 : 2] = False
    return Annotation(b, quality, score, actions=ep.actions * 0.9, kept=kept)


def make_run_dir(tmp_path: Path, with_representations: bool = True, fmt: str = "robomimic") -> Path:
    """Build ``tmp_path/out_s2i`` beside an annotated output dataset of 6 graded demos."""
    eps = synthetic.synthetic_episodes(lengths=(30, 36, 33, 40, 28, 35), seed=1)
    src = tmp_path / ("in.hdf5" if fmt == "robomimic" else f"in_{fmt}")
    out = tmp_path / ("out.hdf5" if fmt == "robomimic" else f"out_{fmt}")
    if fmt in ("robomimic", "npz"):
        synthetic.WRITERS[fmt](src, eps, masks=MASKS)
    else:
        synthetic.WRITERS[fmt](src, eps)
    keys = synthetic.KEYMAPS[fmt]
    with open_dataset(src, keys=keys) as reader:
        anns = {name: _annotation(reader.load(name), i) for i, name in enumerate(reader.names)}
        get_format(fmt).write(reader, out, anns)
    run_dir = tmp_path / "out_s2i"
    run_dir.mkdir()
    demos = [{"name": n, "length": a.length, "demo_score": a.demo_score(),
              "segments": [{"start": int(s), "stop": int(e), "score": float(sc), "quality": int(q)}
                           for s, e, sc, q in zip(a.boundaries[:-1], a.boundaries[1:], a.score, a.quality)]}
             for n, a in anns.items()]
    quality = np.concatenate([a.quality for a in anns.values()])
    summary = {
        "input": str(src), "output": str(out), "format": fmt, "expert": str(src),
        "config": {"selection": {"k": 64}, "optimization": {"angle_tolerance_deg": 75}},
        "keys": {"eef_pos": keys.eef_pos, "eef_quat": keys.eef_quat, "gripper": keys.gripper},
        "counts": {"demos": len(demos), "segments": int(len(quality)), "high": int((quality == HIGH).sum()),
                   "low": int((quality == LOW).sum()), "optimized_segments": int((quality == LOW).sum())},
        "high_share": float((quality == HIGH).mean()), "utilization": 1.0,
        "timings_s": {"segmentation": 0.1, "selection_fit": 2.5, "selection_predict": 0.3, "optimization": 0.2,
                      "write": 0.1},
        "demos": demos,
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    if with_representations:
        rng = np.random.default_rng(0)
        kinds, z, episode, segment = [], [], [], []
        for kind, center, n in (("expert", 0.0, 9), ("positive", 0.3, 60), ("negative", 3.0, 60)):
            z.append(rng.normal(center, 0.5, (n, 16)))
            kinds += [kind] * n
            episode += [""] * n
            segment += [-1] * n
        for d in demos:
            for i, s in enumerate(d["segments"]):
                z.append(rng.normal(0.2 if s["quality"] == HIGH else 2.8, 0.5, (1, 16)))
                kinds.append("mixed")
                episode.append(d["name"])
                segment.append(i)
        np.savez_compressed(run_dir / "representations.npz", z=np.concatenate(z).astype(np.float32),
                            kind=np.array(kinds), episode=np.array(episode), segment=np.array(segment, np.int64))
    return run_dir
