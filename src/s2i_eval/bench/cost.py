"""What a profile's cells cost on this project's 2-core CPU: training and rollouts, in core-seconds."""

from __future__ import annotations

from typing import Mapping

from s2i_eval.bench.protocol import SETTINGS, Profile


#: Per-process speeds on this project's 2-core CPU (one torch thread), measured once on the quick
#: and quick-dp profiles' runs (docs/log/policy-quick.md) and kept as constants: a BC-RNN iteration
#: costs ``train_s_fixed + train_s_per_sample * batch`` seconds, an env step with policy inference
#: ``1 / env_steps_per_s`` (robomimic's RolloutPolicy included). Diffusion Policy, for the quick-dp
#: U-Net (32, 64, 128; ``dp_reference_params`` parameters): ``dp_train_s_per_sample * batch`` per
#: iteration and ``dp_forward_s`` per denoising step of a plan; other U-Nets scale with
#: (parameters / ``dp_reference_params``) ** ``dp_exponent``, the exponent fitted on DP's own
#: 65.8M-parameter U-Net.
SPEEDS = {"train_s_fixed": 0.0257, "train_s_per_sample": 0.00135, "env_steps_per_s": 40.0, "reset_s": 0.05,
          "dp_train_s_per_sample": 0.00168, "dp_forward_s": 0.004, "dp_reference_params": 1.39e6, "dp_exponent": 0.86}


def _diffusion_costs(profile: Profile, speeds: Mapping[str, float]) -> tuple[float, float]:
    """Seconds per training iteration and per planned action of a diffusion profile."""
    import torch

    from s2i_eval.bench.diffusion import build_unet

    cfg = profile.trainer().config
    with torch.device("meta"):  # shapes only: DP's own U-Net would allocate 260 MB just to be counted
        net = build_unet(10, 2 * 19, cfg)  # (pos, 6-D rotation, gripper); 19 obs dims
    params = sum(p.numel() for p in net.parameters())
    scale = (params / speeds["dp_reference_params"]) ** speeds["dp_exponent"]
    per_it = speeds["dp_train_s_per_sample"] * profile.batch_size * scale
    per_step = speeds["dp_forward_s"] * scale * cfg.inference_steps / cfg.action_steps
    return per_it, per_step


def estimate_seconds(profile: Profile, speeds: Mapping[str, float] = SPEEDS, mean_episode_share: float = 0.75) -> dict[str, float]:
    """Rough cost of a profile's cells: training + rollouts, episodes lasting ``mean_episode_share`` of the horizon.

    Data preparation (simulation, the S2I pipeline) is not included: minutes per setting.
    """
    rolled_out = sum(profile.episodes_at(it) for it in profile.checkpoints)  # episodes per cell
    if profile.policy == "diffusion":
        per_it, per_step = _diffusion_costs(profile, speeds)
    else:
        per_it, per_step = speeds["train_s_fixed"] + speeds["train_s_per_sample"] * profile.batch_size, 0.0
    train = eval_ = 0.0
    n = len(profile.methods) * len(profile.seeds)
    for s in profile.settings:
        steps = rolled_out * SETTINGS[s].horizon * mean_episode_share
        train += n * profile.iterations * per_it
        eval_ += n * (steps * (1 / speeds["env_steps_per_s"] + per_step) + rolled_out * speeds["reset_s"])
    total = train + eval_
    return {"train_core_s": train, "eval_core_s": eval_, "core_s": total, "wall_s": total / profile.workers}
