from pathlib import Path

import h5py
import numpy as np
import pytest

from s2i.errors import ConfigError, DataError
from s2i_eval.sim.hdf5 import load_ground_truth, phase_runs, segment_ground_truth


def _write_gt(path: Path) -> Path:
    flags = np.zeros(20, dtype=bool)
    flags[2:4] = True  # 2 of the first 10 steps: 20% (not more than 20%)
    flags[12:15] = True  # 3 of the last 10: 30%
    with h5py.File(path, "w") as f:
        f.attrs["kinds"] = '["none", "wobble"]'
        g = f.create_group("demo_1")
        g["flags"], g["kinds"] = flags, flags.astype(np.int8)
        phase = np.repeat(np.arange(4, dtype=np.int8), 5)
        b, s = phase_runs(phase)
        g["phase"], g["phase_boundaries"], g["phase_sequence"] = phase, b, s
        g.attrs["level"], g.attrs["operator_id"] = "worse", 4
    return path


def test_segment_ground_truth_threshold(tmp_path: Path) -> None:
    path = _write_gt(tmp_path / "x.gt.hdf5")
    gt = load_ground_truth(path)
    assert gt["demo_1"].level == "worse" and gt["demo_1"].operator_id == 4
    assert gt.kinds == ("none", "wobble")
    assert segment_ground_truth(gt, "demo_1", [0, 10, 20]).tolist() == [False, True]
    assert segment_ground_truth(path, "demo_1", [0, 10, 20], low_fraction=0.1).tolist() == [True, True]
    assert segment_ground_truth(gt, "demo_1", [0, 2, 4, 20]).tolist() == [False, True, False]


def test_segment_ground_truth_rejects_bad_boundaries(tmp_path: Path) -> None:
    gt = load_ground_truth(_write_gt(tmp_path / "x.gt.hdf5"))
    for bad in ([0, 10], [1, 20], [0, 10, 10, 20], [0]):
        with pytest.raises(DataError, match="boundaries"):
            segment_ground_truth(gt, "demo_1", bad)
    with pytest.raises(DataError, match="no ground truth"):
        segment_ground_truth(gt, "demo_9", [0, 20])
    with pytest.raises(ConfigError):
        segment_ground_truth(gt, "demo_1", [0, 20], low_fraction=1.0)
    with pytest.raises(DataError, match="no ground-truth file"):
        load_ground_truth(tmp_path / "missing.gt.hdf5")


def test_phase_runs() -> None:
    b, s = phase_runs(np.array([0, 0, 1, 1, 1, 0, 2]))
    assert b.tolist() == [0, 2, 5, 6, 7] and s.tolist() == [0, 1, 0, 2]
