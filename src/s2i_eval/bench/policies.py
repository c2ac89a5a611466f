"""BC-RNN (robomimic, as a library), and what every policy trainer shares (see also :mod:`s2i_eval.bench.diffusion`).

Trainers follow the paper's protocol (section IV-A, "Protocols"): a fixed number of training
iterations, each on a batch sampled at random (with replacement) from the processed dataset,
whatever that dataset's size, with a checkpoint every ``checkpoint_every`` iterations.

A trainer is a generator: ``train(dataset, seed)`` yields ``(iteration, policy)`` at every
checkpoint, pausing training while the caller evaluates that policy, so no checkpoint needs to be
written to disk. A trainer with ``resumable = True`` also takes ``state=DIR``: when the caller
asks for more after a checkpoint, it saves its whole training state there (weights, optimizer,
random states, position in the batch sequence) before it goes on, and a later ``train`` with the
same ``DIR`` continues from the last save with the same batches and random draws as a run that
was never stopped (a benchmark cell that is killed loses at most one checkpoint interval). A
policy has ``reset()`` (start of an episode) and ``act(obs) -> (Da,) action`` where ``obs`` maps
the dataset's observation keys to (D,) arrays.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Mapping, Protocol

import numpy as np

from s2i.errors import ConfigError, DataError, MissingDependencyError
from s2i.formats.base import WEIGHT
from s2i.formats.robomimic import RobomimicReader

#: robomimic's low-dim observation keys for the state-based benchmark (paper, section IV-A).
OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")


class Policy(Protocol):
    def reset(self) -> None: ...

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray: ...


class Trainer(Protocol):
    name: str
    iterations: int
    checkpoint_every: int

    def train(self, dataset: Path, seed: int) -> Iterator[tuple[int, Policy]]: ...


def import_torch():
    """The ``torch`` module, or a MissingDependencyError that says how to install it."""
    try:
        import torch
    except ImportError as exc:  # pragma: no cover - torch is in the bench extra
        raise MissingDependencyError("the policy benchmark needs torch: pip install 's2i[bench]'") from exc
    return torch


def checkpoints_of(iterations: int, every: int) -> list[int]:
    """Iterations at which a checkpoint is taken: every ``every`` iterations, ending at ``iterations``."""
    if iterations < 1 or every < 1:
        raise ConfigError(f"iterations ({iterations}) and checkpoint_every ({every}) must be >= 1")
    if iterations % every:
        raise ConfigError(f"iterations ({iterations}) must be a multiple of checkpoint_every ({every})")
    return list(range(every, iterations + 1, every))


def dataset_shapes(path: Path, obs_keys: tuple[str, ...]) -> tuple[dict[str, tuple[int, ...]], int]:
    """Observation shapes ``{key: (D,)}`` and the action dimension of a robomimic dataset."""
    with RobomimicReader(path) as r:
        name = min(r.names)  # the first in HDF5's order of names; every demo has the same shapes
        has = r.obs_keys(name)
        missing = [k for k in obs_keys if k not in has]
        if missing:
            raise DataError(
                f"{path}: obs keys {', '.join(missing)} missing (has {', '.join(has)}); "
                "the state-based benchmark needs robomimic's low-dim keys"
            )
        return {k: tuple(r.values(name, f"obs/{k}").shape[1:]) for k in obs_keys}, int(r.values(name, "actions").shape[1])


def random_batches(dataset, batch_size: int, iterations: int, seed: int, weights: np.ndarray | None = None,
                   skip: int = 0):
    """A DataLoader of ``iterations`` batches drawn with replacement (the paper's protocol).

    Args:
        weights: (len(dataset),) non-negative sampling weights, one per training window; None
            draws uniformly.
        skip: leave out the first ``skip`` batches (a resumed run): the window indices are drawn
            as for the whole run, so batch ``skip + 1`` is the one an unstopped run would see.
    """
    torch = import_torch()
    from torch.utils.data import DataLoader, RandomSampler, WeightedRandomSampler

    gen = torch.Generator().manual_seed(int(seed))
    n = iterations * batch_size
    if weights is None:
        sampler = RandomSampler(dataset, replacement=True, num_samples=n, generator=gen)
    else:
        if len(weights) != len(dataset):
            raise DataError(f"{len(weights)} sampling weights for {len(dataset)} training windows")
        sampler = WeightedRandomSampler(torch.as_tensor(weights, dtype=torch.float64), n, replacement=True, generator=gen)
    if skip:
        sampler = list(sampler)[skip * batch_size:]  # the sampler draws from its own generator only
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler, num_workers=0, drop_last=True)


def training_digest(path: Path) -> str:
    """12 hex digits of SHA-256 over what a policy trains on in a method's file: per demo (in
    order) its actions, low-dim observations and ``s2i_weight``, floats as float32 (the trainers'
    tensors; float64 arrays that differ in their last bits, as relabeled actions do across CPU
    families, train the same policy). A finished benchmark cell keeps it, so a cell trained on
    other data (e.g. before a default of s2i changed) is not mixed with new ones."""
    import hashlib

    h = hashlib.sha256()
    with RobomimicReader(path) as r:
        for name in sorted(r.names, key=lambda n: int(n.split("_")[-1])):
            keys = ["actions", *(f"obs/{k}" for k in r.obs_keys(name)), *([WEIGHT] if r.has(name, WEIGHT) else [])]
            for k in keys:
                a = r.values(name, k)
                a = np.ascontiguousarray(a.astype(np.float32) if a.dtype.kind == "f" else a)
                h.update(f"{name}/{k}:{a.dtype.str}:{a.shape}".encode())
                h.update(a.tobytes())
    return h.hexdigest()[:12]


def _optimizer_states(optimizers: Mapping) -> dict:
    """robomimic's ``{name: optimizer | [optimizer, ...] | None}`` as state dicts (also schedulers)."""
    def one(o):
        return None if o is None else ([x.state_dict() for x in o] if isinstance(o, list) else o.state_dict())
    return {k: one(v) for k, v in optimizers.items()}


def _load_optimizer_states(optimizers: Mapping, states: Mapping) -> None:
    for k, o in optimizers.items():
        if o is None:
            continue
        for x, st in zip(o, states[k]) if isinstance(o, list) else [(o, states[k])]:
            x.load_state_dict(st)


TRAIN_STATE = "train_state.pt"


def sampling_weights(path: Path, demos: list[str] | None = None) -> np.ndarray | None:
    """Per-window sampling weights of a method's dataset, or None if it asks for uniform draws.

    A dataset written by a method with ``sample_weights`` (``s2i_weighted``) carries a per-step
    ``s2i_weight`` in every demo. Both trainers make one training window per step (the window
    starting there, padded at the demo's end), so a window's weight is its first step's.

    Args:
        demos: the demo order of the trainer's windows (default: the file's order, HDF5's order of names).

    Returns:
        (sum of demo lengths,) float64 weights in that order, or None.
    """
    import json

    with RobomimicReader(path) as r:
        meta = json.loads(r.attrs.get("s2i_bench", "{}"))
        if not meta.get("sample_weights"):
            return None
        demos = sorted(r.names) if demos is None else list(demos)  # sorted: HDF5's order of names
        missing = [d for d in demos if not r.has(d, WEIGHT)]
        if missing:
            raise DataError(f"{path}: asks for weighted sampling but demos {', '.join(missing[:3])} have no s2i_weight; rewrite it with `s2i bench`")
        w = np.concatenate([r.values(d, WEIGHT).astype(np.float64) for d in demos])
    if not np.isfinite(w).all() or (w < 0).any() or not w.sum() > 0:
        raise DataError(f"{path}: s2i_weight must be finite, >= 0 and not all 0 (min {w.min():.3g}, sum {w.sum():.3g})")
    return w


# --------------------------------------------------------------------------------------------
# BC-RNN through robomimic


@dataclass(frozen=True)
class BCRNNConfig:
    """BC-RNN low-dim as robomimic's paper configs set it for MH data (``bc_rnn``, low_dim)."""

    iterations: int = 200_000  # the paper: 2000 epochs x 100 iterations
    checkpoint_every: int = 10_000  # the paper: every 100 epochs
    batch_size: int = 100
    seq_length: int = 10  # sequence length and RNN horizon
    hidden_dim: int = 400
    num_layers: int = 2
    gmm_modes: int = 5
    learning_rate: float = 1e-4
    obs_keys: tuple[str, ...] = OBS_KEYS

    def __post_init__(self) -> None:
        checkpoints_of(self.iterations, self.checkpoint_every)
        if self.batch_size < 1 or self.seq_length < 1 or self.hidden_dim < 1 or self.gmm_modes < 1:
            raise ConfigError("batch_size, seq_length, hidden_dim and gmm_modes must be >= 1")
        if not self.learning_rate > 0:
            raise ConfigError(f"learning_rate must be > 0, got {self.learning_rate}")


def robomimic_config(cfg: BCRNNConfig, seed: int):
    """robomimic's ``bc`` config with the RNN and GMM heads on (what ``bc_rnn`` low-dim uses)."""
    try:
        from robomimic.config import config_factory
    except ImportError as exc:
        raise MissingDependencyError("BC-RNN needs robomimic: pip install 's2i[bench]'") from exc
    config = config_factory("bc")
    with config.values_unlocked():
        config.train.seq_length = cfg.seq_length
        config.train.batch_size = cfg.batch_size
        config.train.seed = int(seed)
        config.train.cuda = False
        config.train.hdf5_cache_mode = "all"
        config.train.hdf5_load_next_obs = False
        config.train.dataset_keys = ["actions"]
        config.algo.rnn.enabled = True
        config.algo.rnn.horizon = cfg.seq_length
        config.algo.rnn.hidden_dim = cfg.hidden_dim
        config.algo.rnn.num_layers = cfg.num_layers
        config.algo.actor_layer_dims = ()
        config.algo.gmm.enabled = True
        config.algo.gmm.num_modes = cfg.gmm_modes
        config.algo.optim_params.policy.learning_rate.initial = cfg.learning_rate
        config.observation.modalities.obs.low_dim = list(cfg.obs_keys)
    return config


class RobomimicPolicy:
    """A robomimic algorithm wrapped for rollouts: ``reset`` clears the RNN state, ``act`` is one step."""

    def __init__(self, algo) -> None:
        from robomimic.algo import RolloutPolicy

        self._rollout = RolloutPolicy(algo)

    def reset(self) -> None:
        self._rollout.start_episode()

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        torch = import_torch()
        with torch.no_grad():
            return np.asarray(self._rollout(dict(obs)), dtype=np.float64)


@dataclass
class BCRNNTrainer:
    """Trains robomimic's BC-RNN-GMM on one dataset; yields a rollout policy at each checkpoint."""

    config: BCRNNConfig = field(default_factory=BCRNNConfig)
    name: str = "bc_rnn"
    resumable = True

    @property
    def iterations(self) -> int:
        return self.config.iterations

    @property
    def checkpoint_every(self) -> int:
        return self.config.checkpoint_every

    def train(self, dataset: Path, seed: int, state: Path | None = None) -> Iterator[tuple[int, RobomimicPolicy]]:
        """Yield ``(iteration, policy)`` at each checkpoint; with ``state``, save and resume there
        (see the module docstring). A saved state of another dataset, seed or configuration is an error."""
        from s2i.io import atomic_path

        torch = import_torch()
        import robomimic.utils.obs_utils as ObsUtils
        from robomimic.algo import algo_factory
        from robomimic.utils.dataset import SequenceDataset

        cfg = self.config
        torch.manual_seed(int(seed))
        np.random.seed(int(seed) % 2**32)  # robomimic draws some initialisation from numpy's global state
        config = robomimic_config(cfg, seed)
        shapes, ac_dim = dataset_shapes(dataset, cfg.obs_keys)
        # robomimic prints its obs spec and progress bars; keep the benchmark's own progress readable.
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            ObsUtils.initialize_obs_utils_with_config(config)
            data = SequenceDataset(
                hdf5_path=str(dataset),
                obs_keys=cfg.obs_keys,
                dataset_keys=("actions",),
                frame_stack=1,
                seq_length=cfg.seq_length,
                pad_frame_stack=True,
                pad_seq_length=True,
                get_pad_mask=False,
                goal_mode=None,
                hdf5_cache_mode="all",
                hdf5_use_swmr=True,
                hdf5_normalize_obs=False,
                filter_by_attribute=None,
                load_next_obs=False,
            )
        algo = algo_factory("bc", config, obs_key_shapes=shapes, ac_dim=ac_dim, device=torch.device("cpu"))
        # windows are indexed demo by demo in data.demos order, one per step (pad_seq_length)
        weights = sampling_weights(dataset, list(data.demos))
        saved = key = None
        if state is not None:
            key = {"dataset": training_digest(dataset), "seed": int(seed), "config": repr(cfg)}
            saved = _load_train_state(state, key)
        start = saved["iteration"] if saved else 0
        loader = iter(random_batches(data, cfg.batch_size, cfg.iterations, seed, weights, skip=start))
        if saved:  # after iter(): creating the iterator draws from torch's global generator once
            algo.deserialize(saved["nets"])
            _load_optimizer_states(algo.optimizers, saved["optimizers"])
            _load_optimizer_states(algo.lr_schedulers, saved["lr_schedulers"])
            torch.set_rng_state(saved["torch_rng"])
            np.random.set_state(saved["numpy_rng"])
        marks = set(checkpoints_of(cfg.iterations, cfg.checkpoint_every))
        algo.set_train()
        for it, batch in enumerate(loader, start=start + 1):
            inp = algo.process_batch_for_training(batch)
            inp = algo.postprocess_batch_for_training(inp, obs_normalization_stats=None)
            algo.train_on_batch(inp, epoch=it // 100, validate=False)
            if it in marks:
                yield it, RobomimicPolicy(algo)
                algo.set_train()
                if state is not None and it < cfg.iterations:
                    # Saved when the caller asks for more, i.e. after its evaluation, so the
                    # random states are those the next training step starts from.
                    state.mkdir(parents=True, exist_ok=True)
                    with atomic_path(state / TRAIN_STATE) as tmp:
                        torch.save({
                            "key": key, "iteration": it, "nets": algo.serialize(),
                            "optimizers": _optimizer_states(algo.optimizers),
                            "lr_schedulers": _optimizer_states(algo.lr_schedulers),
                            "torch_rng": torch.get_rng_state(), "numpy_rng": np.random.get_state(),
                        }, tmp)


def _load_train_state(state: Path, key: dict) -> dict | None:
    """The saved training state in ``state``, or None; refuses one saved for another run."""
    torch = import_torch()
    path = state / TRAIN_STATE
    if not path.exists():
        return None
    saved = torch.load(path, weights_only=False)
    if saved.get("key") != key:
        raise ConfigError(
            f"{path} holds the training state of another run (dataset, seed or configuration differ); "
            "remove it to start this one afresh"
        )
    return saved
