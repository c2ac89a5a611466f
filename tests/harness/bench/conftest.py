"""Fixtures of the benchmark's tests: tiny robomimic files built here, no network, no s2i_eval.sim."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench_data import synthetic


@pytest.fixture
def mixed_h5(tmp_path: Path) -> Path:
    """6 random-walk demos (40-49 steps) with mask/better|okay|worse."""
    return synthetic(tmp_path / "mixed.hdf5", n_demos=6, length=40, seed=3)


@pytest.fixture
def annotated_h5(mixed_h5: Path, tmp_path: Path) -> Path:
    """An S2I-style output of ``mixed_h5`` without the (torch) selector: 4 segments per demo,
    labels alternating high/low (demo 0 all high, demo 1 all low), low segments optimized."""
    from s2i.episode import HIGH, LOW
    from s2i.formats import get_format, open_dataset
    from s2i.pipeline import RunConfig, annotate_episode

    out = tmp_path / "annotated.hdf5"
    cfg = RunConfig(optimize="low")
    anns = {}
    with open_dataset(mixed_h5) as reader:
        for i, name in enumerate(reader.names):
            ep = reader.load(name)
            b = np.linspace(0, ep.length, 5).astype(np.int64)
            q = np.array([HIGH, LOW, HIGH, LOW], dtype=np.int8)
            if i == 0:
                q[:] = HIGH
            elif i == 1:
                q[:] = LOW
            anns[name], _ = annotate_episode(ep, cfg, "relative", boundaries=b, quality=q)
        get_format("robomimic").write(reader, out, anns, {"config": cfg.to_dict(), "action_type": "relative"})
    return out
