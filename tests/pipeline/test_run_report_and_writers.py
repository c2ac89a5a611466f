"""`s2i run` end to end on inputs written by the formats' own libraries, and the report's numbers
checked against the run's own dataset (not against the summary it was rendered from)."""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from lerobot_helpers import require
from s2i.cli.main import app
from s2i.formats import open_dataset
from s2i_eval.testing import datasets as synthetic

FAST = ["--num-positive", "8", "--num-negative", "8", "--epochs", "1", "--image-size", "32", "-q"]


def _cell(page: str, key: str) -> str:
    m = re.search(rf'<tr><th class="l">{re.escape(key)}</th><td>([^<]*)</td></tr>', page)
    assert m, f"no row {key!r} in the report"
    return m.group(1)


def test_report_numbers_match_the_written_dataset(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    pytest.importorskip("torch")
    src = synthetic.write_robomimic(tmp_path / "in.hdf5", synthetic.synthetic_episodes(lengths=(40, 45, 38, 50, 42)))
    out = tmp_path / "out.hdf5"
    r = CliRunner().invoke(app, ["run", str(src), "--expert-demos", "demo_0", "-o", str(out), *FAST])
    assert r.exit_code == 0, r.output
    page = (tmp_path / "out_s2i" / "report" / "index.html").read_text()
    # Recount everything from the dataset s2i wrote.
    segments = high = low = steps = 0
    rows = {}
    with h5py.File(out) as f:
        for name, g in f["data"].items():
            b = g["s2i_boundaries"][()]
            q = g["s2i_quality"][()][b[:-1]]
            segments += len(q)
            high += int((q == 1).sum())
            low += int((q == 0).sum())
            steps += len(g["actions"])
            rows[name] = (len(g["actions"]), len(q), int((q == 1).sum()), int((q == 0).sum()))
    assert _cell(page, "demos") == "5"
    assert _cell(page, "segments") == str(segments)
    assert _cell(page, "high") == str(high) and _cell(page, "low") == str(low)
    assert _cell(page, "steps") == str(steps)
    assert _cell(page, "high share (segments)") == f"{high / segments:.3f}"
    assert _cell(page, "utilization") == "1.000"
    for name, (length, n_seg, n_high, n_low) in rows.items():
        row = re.search(rf'<td class="l">{name}</td><td>(\d+)</td><td>(\d+)</td><td>(\d+)</td><td>(\d+)</td>', page)
        assert row and tuple(int(x) for x in row.groups()) == (length, n_seg, n_high, n_low), name


def _lerobot_dataset(root: Path, episodes: list[dict]) -> Path:
    """A dataset written by LeRobot's own writer (LeRobotDataset.create / add_frame / save_episode / finalize)."""
    lerobot_dataset = require("lerobot.datasets.lerobot_dataset")
    features = {
        "observation.state": {"dtype": "float32", "shape": (9,), "names": synthetic.STATE_NAMES},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
    }
    ds = lerobot_dataset.LeRobotDataset.create(repo_id="local/s2i_test", fps=20, root=root, features=features,
                                               use_videos=False)
    for ep in episodes:
        state = np.concatenate([ep["robot0_eef_pos"], ep["robot0_eef_quat"], ep["robot0_gripper_qpos"]], axis=1)
        for t in range(len(ep["actions"])):
            ds.add_frame({"observation.state": state[t].astype(np.float32), "action": ep["actions"][t].astype(np.float32),
                          "task": "lift the cube"})
        ds.save_episode()
    ds.finalize()
    return root


def test_run_on_a_dataset_written_by_lerobot(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("torch")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    eps = synthetic.synthetic_episodes(lengths=(40, 45, 38, 50))
    src = _lerobot_dataset(tmp_path / "in_lerobot", eps)
    out = tmp_path / "out_lerobot"
    keys = ["--eef-pos-key", "observation.state[0:3]", "--eef-quat-key", "observation.state[3:7]",
            "--gripper-key", "observation.state[7:9]"]
    r = CliRunner().invoke(app, ["run", str(src), "--expert-demos", "episode_0", "-o", str(out), "--no-report", *keys, *FAST])
    assert r.exit_code == 0, r.output
    # LeRobot reads the output back, and the actions it trains on are finite and as long as the input.
    lerobot_dataset = require("lerobot.datasets.lerobot_dataset")
    back = lerobot_dataset.LeRobotDataset("local/s2i_test", root=out)
    assert back.num_episodes == len(eps) and back.num_frames == sum(len(e["actions"]) for e in eps)
    with open_dataset(out, keys=synthetic.KEYMAPS["lerobot"]) as reader:
        for name in reader.names:
            ann = reader.annotation(name)
            assert ann is not None and np.isfinite(ann.score).all()
            if ann.actions is not None:
                assert np.isfinite(ann.actions).all()
