"""State-based Diffusion Policy with absolute actions: the paper's second policy (section IV-A, Tab. II).

Chi et al.'s low-dim recipe for robomimic tasks: a 1-D temporal convolutional U-Net whose
residual blocks are FiLM-conditioned on the diffusion step and on the last ``obs_steps = 2``
observations (global conditioning), predicting ``horizon = 16`` actions of which
``action_steps = 8`` are executed before planning again; DDPM with 100 training steps,
squared-cosine noise schedule, epsilon prediction and sample clipping; AdamW (lr 1e-4, weight
decay 1e-6) with a cosine schedule after 500 warm-up steps; an exponential moving average of the
weights (power 0.75) is what gets evaluated; observations and actions are scaled per dimension
to [-1, 1]. Actions are absolute (robomimic's "abs" datasets, see :mod:`s2i_eval.bench.absolute`)
with the orientation as the 6-D rotation representation (the first two columns of the rotation
matrix), which unlike axis-angle has no jump at 180 degrees -- a Panda grasping from above
sits right there.

The noise schedulers, EMA and learning-rate schedule are diffusers' (the library DP is built
on); the network is written here. :class:`DiffusionConfig` defaults are the paper's; the quick
profile shrinks the U-Net and samples with 10 DDIM steps (one of DP's schedulers, same trained
model) so that a CPU can train and roll out in minutes.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np

from s2i_eval.bench.policies import OBS_KEYS, checkpoints_of, import_torch, random_batches, sampling_weights
from s2i.errors import ConfigError, DataError, MissingDependencyError
from s2i.formats.robomimic import RobomimicReader


@dataclass(frozen=True)
class DiffusionConfig:
    """Diffusion Policy (U-Net, low-dim) hyper-parameters; defaults as in Chi et al.'s robomimic configs."""

    iterations: int = 200_000
    checkpoint_every: int = 10_000
    batch_size: int = 256
    learning_rate: float = 1e-4
    weight_decay: float = 1e-6
    warmup_steps: int = 500
    obs_steps: int = 2
    action_steps: int = 8
    horizon: int = 16
    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 256
    train_timesteps: int = 100
    inference_steps: int = 100
    sampler: str = "ddpm"  # "ddpm" (DP's default) or "ddim"
    ema_power: float = 0.75
    obs_keys: tuple[str, ...] = OBS_KEYS

    def __post_init__(self) -> None:
        checkpoints_of(self.iterations, self.checkpoint_every)
        if self.sampler not in ("ddpm", "ddim"):
            raise ConfigError(f"sampler must be ddpm or ddim, got {self.sampler!r}")
        if self.horizon < self.obs_steps - 1 + self.action_steps:
            raise ConfigError("horizon must cover obs_steps - 1 + action_steps actions")
        if self.horizon % 2 ** (len(self.down_dims) - 1):
            raise ConfigError(f"horizon ({self.horizon}) must be divisible by 2**(len(down_dims) - 1)")
        if not 1 <= self.inference_steps <= self.train_timesteps:
            raise ConfigError("inference_steps must be between 1 and train_timesteps")
        if any(d % self.n_groups for d in self.down_dims):
            raise ConfigError(f"every down_dims entry must be divisible by n_groups ({self.n_groups})")


# --------------------------------------------------------------------------------------------
# Action representation and normalization


def encode_actions(actions: np.ndarray) -> np.ndarray:
    """(N, 7) absolute actions (position, rotation vector, gripper) -> (N, 10) (position, 6-D rotation, gripper)."""
    from scipy.spatial.transform import Rotation

    if actions.ndim != 2 or actions.shape[1] < 7:
        raise DataError(f"absolute actions must be (N, >=7): position, rotation vector, gripper; got {actions.shape}")
    mat = Rotation.from_rotvec(actions[:, 3:6]).as_matrix()  # (N, 3, 3)
    six = mat[:, :, :2].transpose(0, 2, 1).reshape(len(actions), 6)  # first column, then second
    return np.concatenate([actions[:, :3], six, actions[:, 6:]], axis=1)


def decode_actions(features: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_actions`; the 6-D part is orthonormalized (Gram-Schmidt) first."""
    from scipy.spatial.transform import Rotation

    a, b = features[:, 3:6], features[:, 6:9]
    x = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
    b = b - (x * b).sum(1, keepdims=True) * x
    y = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
    mat = np.stack([x, y, np.cross(x, y)], axis=2)  # columns
    return np.concatenate([features[:, :3], Rotation.from_matrix(mat).as_rotvec(), features[:, 9:]], axis=1)


@dataclass(frozen=True)
class RangeNormalizer:
    """Per-dimension affine map of the training data's [min, max] onto [-1, 1] (DP's "limits" mode)."""

    center: np.ndarray  # (D,)
    half_range: np.ndarray  # (D,); 1 where the data is constant

    @classmethod
    def fit(cls, x: np.ndarray) -> "RangeNormalizer":
        lo, hi = x.min(axis=0), x.max(axis=0)
        half = (hi - lo) / 2
        return cls((hi + lo) / 2, np.where(half < 1e-4, 1.0, half))

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return (x - self.center) / self.half_range

    def unnormalize(self, x: np.ndarray) -> np.ndarray:
        return x * self.half_range + self.center


def load_windows(path: Path, cfg: DiffusionConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Observations, encoded actions and the index windows of every training sample of a robomimic file.

    Returns:
        obs (S, Do), actions (S, Da) over all demos concatenated, and for each of the S samples
        the indices (S, obs_steps) of its observations and (S, horizon) of its actions; windows
        are padded at the demo's ends by repeating the first / last step (DP's sampler padding).
    """
    obs, act, obs_idx, act_idx = [], [], [], []
    offset = 0
    with RobomimicReader(path) as r:
        for name in sorted(r.names):  # HDF5's order of names, the order sampling_weights gives too
            missing = [k for k in cfg.obs_keys if k not in r.obs_keys(name)]
            if missing:
                raise DataError(f"{path}: {name} lacks obs keys {', '.join(missing)} the state-based policy needs")
            actions = r.values(name, "actions")
            T = actions.shape[0]
            obs.append(np.concatenate([r.values(name, f"obs/{k}").reshape(T, -1) for k in cfg.obs_keys], axis=1))
            act.append(encode_actions(actions))
            start = np.arange(T)[:, None] - (cfg.obs_steps - 1)
            obs_idx.append(offset + np.clip(start + np.arange(cfg.obs_steps), 0, T - 1))
            act_idx.append(offset + np.clip(start + np.arange(cfg.horizon), 0, T - 1))
            offset += T
    return np.concatenate(obs), np.concatenate(act), np.concatenate(obs_idx), np.concatenate(act_idx)


# --------------------------------------------------------------------------------------------
# The conditional 1-D U-Net


def build_unet(action_dim: int, cond_dim: int, cfg: DiffusionConfig):
    """A ConditionalUnet1D as in Chi et al.: ``net(x (B, H, Da), t (B,), cond (B, C)) -> (B, H, Da)``."""
    torch = import_torch()
    nn = torch.nn

    def conv_block(i: int, o: int) -> nn.Module:
        return nn.Sequential(nn.Conv1d(i, o, cfg.kernel_size, padding=cfg.kernel_size // 2), nn.GroupNorm(cfg.n_groups, o), nn.Mish())

    class ResBlock(nn.Module):
        def __init__(self, i: int, o: int, c: int) -> None:
            super().__init__()
            self.block1, self.block2 = conv_block(i, o), conv_block(o, o)
            self.film = nn.Sequential(nn.Mish(), nn.Linear(c, 2 * o))  # per-channel scale and bias
            self.skip = nn.Conv1d(i, o, 1) if i != o else nn.Identity()

        def forward(self, x, cond):
            h = self.block1(x)
            scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
            return self.block2(scale * h + bias) + self.skip(x)

    class StepEmbedding(nn.Module):
        def __init__(self, dim: int) -> None:
            super().__init__()
            self.dim = dim
            self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim))

        def forward(self, t):
            half = self.dim // 2
            freq = torch.exp(-math.log(10_000) * torch.arange(half, dtype=torch.float32) / (half - 1))
            arg = t.float()[:, None] * freq[None]
            return self.mlp(torch.cat([arg.sin(), arg.cos()], dim=-1))

    class Unet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            c = cfg.step_embed_dim + cond_dim
            dims = [action_dim, *cfg.down_dims]
            pairs = list(zip(dims[:-1], dims[1:]))
            self.step = StepEmbedding(cfg.step_embed_dim)
            self.down = nn.ModuleList(
                nn.ModuleList([ResBlock(i, o, c), ResBlock(o, o, c),
                               nn.Conv1d(o, o, 3, 2, 1) if k < len(pairs) - 1 else nn.Identity()])
                for k, (i, o) in enumerate(pairs)
            )
            mid = cfg.down_dims[-1]
            self.mid = nn.ModuleList([ResBlock(mid, mid, c), ResBlock(mid, mid, c)])
            self.up = nn.ModuleList(
                nn.ModuleList([ResBlock(2 * o, i, c), ResBlock(i, i, c), nn.ConvTranspose1d(i, i, 4, 2, 1)])
                for i, o in reversed(pairs[1:])
            )
            first = cfg.down_dims[0]
            self.final = nn.Sequential(conv_block(first, first), nn.Conv1d(first, action_dim, 1))

        def forward(self, x, t, cond):
            g = torch.cat([self.step(t), cond], dim=-1)
            x = x.transpose(1, 2)
            skips = []
            for r1, r2, down in self.down:
                x = r2(r1(x, g), g)
                skips.append(x)
                x = down(x)
            for r in self.mid:
                x = r(x, g)
            for r1, r2, up in self.up:  # the top level's skip is not used (as in DP)
                x = up(r2(r1(torch.cat([x, skips.pop()], dim=1), g), g))
            return self.final(x).transpose(1, 2)

    return Unet()


def _diffusers():
    try:
        import diffusers
    except ImportError as exc:
        raise MissingDependencyError("Diffusion Policy needs diffusers: pip install 's2i[bench]'") from exc
    return diffusers


def noise_scheduler(cfg: DiffusionConfig, sampler: str = "ddpm"):
    d = _diffusers()
    kwargs = dict(num_train_timesteps=cfg.train_timesteps, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                  prediction_type="epsilon")
    return d.DDIMScheduler(**kwargs) if sampler == "ddim" else d.DDPMScheduler(variance_type="fixed_small", **kwargs)


# --------------------------------------------------------------------------------------------
# Policy and trainer


class DiffusionRolloutPolicy:
    """Receding-horizon control: plan ``horizon`` actions, execute ``action_steps``, plan again.

    ``act(obs)`` takes the dataset's observation keys and returns a (7,) absolute action.
    Sampling draws from torch's global generator, which the rollout seeds per episode.
    """

    def __init__(self, net, cfg: DiffusionConfig, obs_norm: RangeNormalizer, act_norm: RangeNormalizer) -> None:
        self.net, self.cfg, self.obs_norm, self.act_norm = net, cfg, obs_norm, act_norm
        self.scheduler = noise_scheduler(cfg, cfg.sampler)
        self.reset()

    def reset(self) -> None:
        self._obs: deque = deque(maxlen=self.cfg.obs_steps)
        self._plan: deque = deque()

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        o = self.obs_norm.normalize(np.concatenate([np.ravel(obs[k]) for k in self.cfg.obs_keys]))
        while len(self._obs) < self.cfg.obs_steps - 1:  # first step: the history is the first observation
            self._obs.append(o)
        self._obs.append(o)
        if not self._plan:
            start = self.cfg.obs_steps - 1
            self._plan.extend(self.sample()[start:start + self.cfg.action_steps])
        return self._plan.popleft()

    def sample(self) -> np.ndarray:
        """(horizon, 7) absolute actions planned from the current observation history."""
        torch = import_torch()
        cond = torch.as_tensor(np.concatenate(self._obs), dtype=torch.float32)[None]
        x = torch.randn(1, self.cfg.horizon, len(self.act_norm.center))
        self.scheduler.set_timesteps(self.cfg.inference_steps)
        with torch.no_grad():
            for t in self.scheduler.timesteps:
                eps = self.net(x, t.expand(1), cond)
                x = self.scheduler.step(eps, t, x).prev_sample
        return decode_actions(self.act_norm.unnormalize(x[0].numpy().astype(np.float64)))


@dataclass
class DiffusionTrainer:
    """Trains a state-based Diffusion Policy on one absolute-action dataset; yields the EMA policy at each checkpoint."""

    config: DiffusionConfig = field(default_factory=DiffusionConfig)
    name: str = "diffusion"

    @property
    def iterations(self) -> int:
        return self.config.iterations

    @property
    def checkpoint_every(self) -> int:
        return self.config.checkpoint_every

    def train(self, dataset: Path, seed: int) -> Iterator[tuple[int, DiffusionRolloutPolicy]]:
        import copy

        torch = import_torch()
        d = _diffusers()
        from diffusers.training_utils import EMAModel

        cfg = self.config
        torch.manual_seed(int(seed))
        obs, act, obs_idx, act_idx = load_windows(Path(dataset), cfg)
        obs_norm, act_norm = RangeNormalizer.fit(obs), RangeNormalizer.fit(act)
        obs_t = torch.as_tensor(obs_norm.normalize(obs), dtype=torch.float32)
        act_t = torch.as_tensor(act_norm.normalize(act), dtype=torch.float32)
        obs_idx_t, act_idx_t = torch.as_tensor(obs_idx), torch.as_tensor(act_idx)
        net = build_unet(act.shape[1], obs.shape[1] * cfg.obs_steps, cfg)
        ema_net = copy.deepcopy(net).eval()
        ema = EMAModel(net.parameters(), decay=0.9999, min_decay=0.0, use_ema_warmup=True, inv_gamma=1.0, power=cfg.ema_power)
        opt = torch.optim.AdamW(net.parameters(), lr=cfg.learning_rate, betas=(0.95, 0.999), weight_decay=cfg.weight_decay)
        lr = d.optimization.get_scheduler("cosine", opt, num_warmup_steps=cfg.warmup_steps, num_training_steps=cfg.iterations)
        scheduler = noise_scheduler(cfg)
        marks = set(checkpoints_of(cfg.iterations, cfg.checkpoint_every))
        weights = sampling_weights(Path(dataset))  # load_windows reads the demos in the file's order too
        loader = random_batches(torch.utils.data.TensorDataset(torch.arange(len(obs_idx))), cfg.batch_size, cfg.iterations, seed, weights)
        net.train()
        for it, (idx,) in enumerate(loader, start=1):
            cond = obs_t[obs_idx_t[idx]].flatten(1)  # (B, obs_steps * Do)
            x0 = act_t[act_idx_t[idx]]  # (B, horizon, Da)
            noise = torch.randn_like(x0)
            t = torch.randint(0, cfg.train_timesteps, (len(idx),))
            loss = torch.nn.functional.mse_loss(net(scheduler.add_noise(x0, noise, t), t, cond), noise)
            opt.zero_grad()
            loss.backward()
            opt.step()
            lr.step()
            ema.step(net.parameters())
            if it in marks:
                ema.copy_to(ema_net.parameters())
                yield it, DiffusionRolloutPolicy(ema_net, cfg, obs_norm, act_norm)
                net.train()
