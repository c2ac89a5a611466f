"""LeRobot's own trainer (`lerobot-train`) on a dataset written by `s2i run`: CPU, offline, a few steps.

Needs an environment where lerobot installs with its dependencies (`make test-lerobot`); elsewhere
it skips.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import lerobot_helpers
import numpy as np
import pytest
from typer.testing import CliRunner

from s2i.cli.main import app
from s2i.formats.lerobot import ACTION_ORIGINAL
from s2i_eval.testing.datasets import synthetic_episodes, write_lerobot

pytest.importorskip("torch")
lerobot_helpers.require("lerobot.scripts.lerobot_train")  # fails to import where lerobot's dependencies are missing
safetensors_torch = lerobot_helpers.require("safetensors.torch")

KEYS = ["--eef-pos-key", "observation.state[x,y,z]", "--eef-quat-key", "observation.state[qx,qy,qz,qw]",
        "--gripper-key", "observation.state[finger_l,finger_r]"]
STEPS = 4


def _lerobot_train() -> list[str]:
    exe = Path(sys.executable).with_name("lerobot-train")
    if not exe.is_file():
        pytest.fail(f"lerobot imports but {exe} is missing; reinstall lerobot")
    return [str(exe)]


@pytest.mark.slow
def test_lerobot_train_on_s2i_output(tmp_path):
    mixed = write_lerobot(tmp_path / "mixed", synthetic_episodes(lengths=(40,) * 6, seed=1))
    expert = write_lerobot(tmp_path / "expert", synthetic_episodes(lengths=(40,) * 3, seed=2))
    out = tmp_path / "mixed_s2i"
    # --optimize all relabels every segment, so the trainer's targets are s2i's actions.
    r = CliRunner().invoke(app, ["run", str(mixed), "--expert", str(expert), "-o", str(out), *KEYS, "--optimize", "all",
                                 "--num-positive", "40", "--num-negative", "40", "--epochs", "1", "-q", "--no-report"])
    assert r.exit_code == 0, r.output
    stats = json.loads((out / "meta/stats.json").read_text())
    assert not np.allclose(stats["action"]["mean"], stats[ACTION_ORIGINAL]["mean"])

    train_dir = tmp_path / "train"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(tmp_path / "hf_lerobot"),
           "HF_HOME": str(tmp_path / "hf"), "WANDB_MODE": "disabled", "CUDA_VISIBLE_DEVICES": ""}
    # ACT on state only (observation.state + observation.environment_state), shrunk to run in seconds.
    cmd = [*_lerobot_train(), "--dataset.repo_id=local/mixed_s2i", f"--dataset.root={out}",
           "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
           "--policy.chunk_size=10", "--policy.n_action_steps=10", "--policy.dim_model=64",
           "--policy.dim_feedforward=128", "--policy.n_heads=2", f"--steps={STEPS}", "--batch_size=4",
           "--num_workers=0", "--log_freq=1", f"--save_freq={STEPS}", "--eval_freq=0", "--seed=0",
           f"--output_dir={train_dir}", "--wandb.enable=false"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]

    losses = [float(v) for v in re.findall(r"step:\S+ .*?\bloss:(\S+)", log)]
    assert len(losses) == STEPS, log[-4000:]
    assert all(math.isfinite(v) for v in losses), losses

    saved = train_dir / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((saved / "config.json").read_text())
    inputs, targets = set(config["input_features"]), set(config["output_features"])
    assert inputs == {"observation.state", "observation.environment_state"}, inputs
    assert targets == {"action"}, targets
    assert not any(k.startswith("s2i_") for k in inputs | targets)
    # The trainer normalizes the targets with the stats s2i recomputed for the relabeled actions.
    (norm_file,) = saved.glob("policy_preprocessor_*normalizer*.safetensors")
    norm = safetensors_torch.load_file(str(norm_file))
    np.testing.assert_allclose(norm["action.mean"].numpy(), stats["action"]["mean"], rtol=1e-5, atol=1e-6)
