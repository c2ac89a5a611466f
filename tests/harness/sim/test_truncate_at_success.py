"""experiments/short_demos/truncate_at_success.py: a generated set cut after each demo's first success."""

import hashlib
from pathlib import Path

import h5py
import numpy as np
import pytest

from experiments.short_demos import truncate_at_success as cut
from s2i.errors import DataError
from s2i_eval.sim.hdf5 import load_ground_truth, phase_runs


def _write_set(stem: Path, first_success: dict[str, int | None], length: int = 12) -> None:
    """X.hdf5 and X.gt.hdf5 with one demo per entry; rewards are 1 from ``first_success`` on."""
    rng = np.random.default_rng(0)
    with h5py.File(f"{stem}.hdf5", "w") as f, h5py.File(f"{stem}.gt.hdf5", "w") as g:
        data = f.create_group("data")
        data.attrs["env_args"] = '{"env_name": "PickPlaceCan"}'
        data.attrs["total"] = length * len(first_success)
        g.attrs["kinds"] = '["none", "freeze"]'
        for name, s in first_success.items():
            d = data.create_group(name)
            d.attrs["num_samples"] = length
            rewards = np.zeros(length)
            if s is not None:
                rewards[s:] = 1.0
            d["rewards"], d["dones"] = rewards, rewards.astype(np.int64)
            d["actions"] = rng.normal(size=(length, 7))
            d["states"] = rng.normal(size=(length, 5))
            d["obs/robot0_eef_pos"] = rng.normal(size=(length, 3))
            d["next_obs/robot0_eef_pos"] = rng.normal(size=(length, 3))
            t = g.create_group(name)
            flags = np.zeros(length, dtype=bool)
            flags[length - 3:] = True  # a mistake the cut removes
            t["flags"], t["kinds"] = flags, flags.astype(np.int8)
            phase = np.repeat(np.arange(3, dtype=np.int8), length // 3)
            b, seq = phase_runs(phase)
            t["phase"], t["phase_boundaries"], t["phase_sequence"] = phase, b, seq
            t.attrs["level"] = "okay"


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_each_demo_ends_on_its_first_successful_step_and_the_inputs_stay(tmp_path: Path) -> None:
    _write_set(tmp_path / "x", {"demo_1": 7, "demo_2": 11})
    _write_set(tmp_path / "x_expert", {"demo_1": 4})
    inputs = sorted(tmp_path.iterdir())
    before = {p.name: _digest(p) for p in inputs}

    kept = cut.truncate(tmp_path / "x.hdf5", tmp_path / "y.hdf5")

    assert kept == {"mixed": 8 + 12, "_expert": 5}
    assert {p.name: _digest(p) for p in inputs} == before
    with h5py.File(tmp_path / "x.hdf5") as src, h5py.File(tmp_path / "y.hdf5") as out:
        assert int(out["data"].attrs["total"]) == 20
        assert out["data"].attrs["env_args"] == src["data"].attrs["env_args"]
        for name, n in (("demo_1", 8), ("demo_2", 12)):
            assert int(out[f"data/{name}"].attrs["num_samples"]) == n
            for key in ("actions", "states", "rewards", "obs/robot0_eef_pos", "next_obs/robot0_eef_pos"):
                np.testing.assert_array_equal(out[f"data/{name}/{key}"][()], src[f"data/{name}/{key}"][:n])
            assert out[f"data/{name}/rewards"][-1] > 0 and (out[f"data/{name}/rewards"][:-1] == 0).all()
    gt = load_ground_truth(tmp_path / "y.gt.hdf5")
    assert gt["demo_1"].flags.tolist() == [False] * 8  # the flagged last 3 steps were cut
    assert gt["demo_1"].phase_boundaries.tolist() == [0, 4, 8, 8]
    assert gt["demo_2"].flags.sum() == 3 and gt["demo_2"].level == "okay"
    assert len(load_ground_truth(tmp_path / "y_expert.gt.hdf5")["demo_1"].flags) == 5


@pytest.mark.parametrize("failing", ["x", "x_expert"])
def test_a_demo_that_never_succeeds_is_an_error_and_writes_nothing(tmp_path: Path, failing: str) -> None:
    for stem in ("x", "x_expert"):
        _write_set(tmp_path / stem, {"demo_1": 7, "demo_2": None if stem == failing else 3})
    with pytest.raises(DataError, match="demo_2 never succeeds"):
        cut.truncate(tmp_path / "x.hdf5", tmp_path / "y.hdf5")
    assert not list(tmp_path.glob("y*"))


def test_a_missing_companion_file_is_an_error_and_writes_nothing(tmp_path: Path) -> None:
    _write_set(tmp_path / "x", {"demo_1": 7})
    _write_set(tmp_path / "x_expert", {"demo_1": 4})
    (tmp_path / "x_expert.gt.hdf5").unlink()
    with pytest.raises(DataError, match="x_expert.gt.hdf5"):
        cut.truncate(tmp_path / "x.hdf5", tmp_path / "y.hdf5")
    assert not list(tmp_path.glob("y*"))


def test_the_script_refuses_to_write_over_its_input(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="never overwrites"):
        cut.main([str(tmp_path / "x.hdf5"), str(tmp_path / "x.hdf5")])
