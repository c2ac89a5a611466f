"""The experiment of the paper's section IV: profiles, data preparation, resumable cells.

A *cell* is one (setting, method, seed): train a policy on the method's processed dataset for a
fixed number of iterations, and at every checkpoint roll it out from the seed's fixed start
states. Each finished cell is one JSON file (written atomically), so an interrupted run resumes
where it stopped and never recomputes a finished cell. Cells run in ``workers`` processes (one
torch thread each), so training and rollouts use both cores of a 2-core machine.

Output folder layout::

    OUT/profile.json                      the resolved profile (a rerun must match it)
    OUT/data/<setting>/mixed.hdf5         mixed-quality dataset (s2i sim, or --dataset)
    OUT/data/<setting>/mixed_expert.hdf5  the 3 expert demos D*
    OUT/data/<setting>/s2i_annotation.json the S2I pipeline's segments and labels, pinned (the S2I
                                          family's input; s2i_labels10_annotation.json: after 10
                                          labels, :mod:`s2i_eval.bench.annotation`)
    OUT/data/<setting>/<method>.hdf5      each method's training set, and <method>.json (utilization)
    OUT/data/<setting>/abs/...            the same for policies on absolute actions (Diffusion Policy):
                                          the data converted to target poses, then every method on it
    OUT/cells/<setting>/<method>/seed_<s>.json
    OUT/results.csv, summary.json, table.md, success.png   (see :mod:`s2i_eval.bench.tables`)
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import shutil
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Mapping

from s2i_eval.bench.annotation import ANNOTATIONS, ensure_annotation
from s2i_eval.bench.methods import METHODS, MethodResult, apply_method, method_spec
from s2i_eval.bench.policies import BCRNNConfig, BCRNNTrainer, checkpoints_of, training_digest
from s2i_eval.bench.machine import machine
from s2i_eval.bench.rollout import horizon_for
from s2i.errors import ConfigError, DataError
from s2i.io import atomic_path

#: The paper's seeds (appendix A).
PAPER_SEEDS = (1, 42, 233, 3407, 9989)


@dataclass(frozen=True)
class Setting:
    """One task setting, e.g. ``lift-10``: a simulated subset and its rollout horizon (robomimic's
    ``experiment.rollout.horizon``, 400 for every task; each episode's success step is recorded, so
    success within a shorter horizon comes from the same rollouts)."""

    name: str
    task: str  # s2i_eval.sim task: lift, can, square
    env_name: str  # robosuite env

    @property
    def horizon(self) -> int:
        return horizon_for(self.env_name)


SETTINGS: dict[str, Setting] = {
    s.name: s
    for s in (
        Setting("lift-10", "lift", "Lift"),
        Setting("lift-30", "lift", "Lift"),
        Setting("can-30", "can", "PickPlaceCan"),
        Setting("can-100", "can", "PickPlaceCan"),
        Setting("square-50", "square", "NutAssemblySquare"),
        Setting("square-150", "square", "NutAssemblySquare"),
    )
}

MAIN_METHODS = ("original", "l2d_oracle", "awe", "s2i")
ALL_METHODS = tuple(METHODS)

#: Policies a profile can train, with their table names.
POLICIES = {"bc_rnn": "BC-RNN", "diffusion": "Diffusion Policy (state)"}


@dataclass(frozen=True)
class Profile:
    """What one benchmark run trains and evaluates.

    Attributes:
        settings, methods, seeds: the grid of cells.
        iterations, checkpoint_every: training length and checkpoint spacing, in iterations
            (batches), the same for every method whatever its dataset's size.
        learning_rate, batch_size: the optimizer's learning rate and batch size (robomimic's BC-RNN:
            1e-4, 100; Diffusion Policy: 1e-4, 256).
        episodes: start states rolled out per checkpoint and seed (the paper: 50).
        last_n: checkpoints averaged for the "last-N" figure (the paper: 10).
        early_episodes: start states rolled out at the checkpoints before the last ``last_n``
            (None: ``episodes``; 0: those checkpoints are not evaluated, only trained through).
        data_seed: seed of the simulated datasets and of the S2I pipeline.
        expert_demos: size of the expert reference set D* (the paper: 3).
        workers: processes running cells in parallel.
        policy: ``bc_rnn`` (relative actions) or ``diffusion`` (state-based Diffusion Policy,
            absolute actions: every method then runs on the absolute-action copy of the data).
        policy_options: further fields of the policy's config (:class:`BCRNNConfig` or
            :class:`~s2i_eval.bench.diffusion.DiffusionConfig`), e.g. a CPU-sized U-Net.
    """

    name: str
    settings: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    iterations: int
    checkpoint_every: int
    episodes: int
    last_n: int
    learning_rate: float = 1e-4
    batch_size: int = 100
    data_seed: int = 0
    expert_demos: int = 3
    workers: int = 2
    policy: str = "bc_rnn"
    policy_options: dict = field(default_factory=dict)
    early_episodes: int | None = None
    description: str = ""

    def __post_init__(self) -> None:
        for s in self.settings:
            if s not in SETTINGS:
                raise ConfigError(f"unknown setting {s!r}; choose from {', '.join(SETTINGS)}")
        for m in self.methods:
            method_spec(m)
        if "original" not in self.methods:
            raise ConfigError("the methods must include 'original': gains are relative to it")
        if not self.seeds or not self.settings:
            raise ConfigError("a profile needs at least one setting and one seed")
        n_ckpt = len(checkpoints_of(self.iterations, self.checkpoint_every))
        if not 1 <= self.last_n <= n_ckpt:
            raise ConfigError(f"last_n ({self.last_n}) must be between 1 and the number of checkpoints ({n_ckpt})")
        if self.episodes < 1 or self.workers < 1 or self.batch_size < 1:
            raise ConfigError("episodes, workers and batch_size must be >= 1")
        if self.early_episodes is not None and not 0 <= self.early_episodes <= self.episodes:
            raise ConfigError(f"early_episodes must be between 0 and episodes ({self.episodes}), got {self.early_episodes}")
        if not self.learning_rate > 0:
            raise ConfigError(f"learning_rate must be > 0, got {self.learning_rate}")
        if self.policy not in POLICIES:
            raise ConfigError(f"unknown policy {self.policy!r}; available: {', '.join(POLICIES)}")
        self.trainer()  # validates policy_options

    @property
    def action_space(self) -> str:
        """The action space the policy trains in: ``relative`` (BC-RNN) or ``absolute`` (Diffusion Policy)."""
        return "absolute" if self.policy == "diffusion" else "relative"

    def trainer(self):
        """The policy trainer of this profile (a fresh one: trainers hold no state between cells)."""
        common = dict(iterations=self.iterations, checkpoint_every=self.checkpoint_every,
                      learning_rate=self.learning_rate, batch_size=self.batch_size)
        try:
            if self.policy == "diffusion":
                from s2i_eval.bench.diffusion import DiffusionConfig, DiffusionTrainer

                return DiffusionTrainer(DiffusionConfig(**common, **self.policy_options))
            return BCRNNTrainer(BCRNNConfig(**common, **self.policy_options))
        except TypeError as exc:
            raise ConfigError(f"policy_options {sorted(self.policy_options)} do not fit policy {self.policy!r}: {exc}") from exc

    @property
    def checkpoints(self) -> list[int]:
        """The iterations at which the trainer stops (evaluated or not, see :meth:`episodes_at`)."""
        return checkpoints_of(self.iterations, self.checkpoint_every)

    @property
    def evaluated(self) -> list[int]:
        """The checkpoints that are rolled out (``episodes_at(it) > 0``)."""
        return [it for it in self.checkpoints if self.episodes_at(it)]

    def episodes_at(self, iteration: int) -> int:
        """Start states rolled out at checkpoint ``iteration``: ``episodes`` in the last-N window,
        ``early_episodes`` before it."""
        if iteration in self.checkpoints[-self.last_n:] or self.early_episodes is None:
            return self.episodes
        return self.early_episodes

    def cells(self) -> list["Cell"]:
        """Every cell, seed-major so that a partial run holds complete seeds for all methods."""
        return [Cell(st, m, sd) for sd in self.seeds for st in self.settings for m in self.methods]

    def to_dict(self) -> dict:
        return asdict(self)

    def fingerprint(self) -> str:
        """Hash of everything that changes a cell's result (not the grid or worker count)."""
        keys = ("iterations", "checkpoint_every", "learning_rate", "batch_size", "episodes", "data_seed", "expert_demos",
                "policy", "policy_options")
        fields = {k: getattr(self, k) for k in keys}
        # The rollout horizons and the start states rolled out at each checkpoint change a cell's records too.
        fields["horizons"] = {name: s.horizon for name, s in SETTINGS.items()}
        fields["episodes_at"] = [self.episodes_at(it) for it in self.checkpoints]
        # The simulated data are family A's (operator model v2) in every profile: the operator model
        # was never a key of a v2 profile's fingerprint (v1's profiles added it).
        blob = json.dumps(fields, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]


_QUICK = Profile(
    name="quick",
    settings=("lift-10", "can-30"),
    methods=MAIN_METHODS,
    seeds=(1, 42),
    iterations=3000,
    checkpoint_every=1000,
    episodes=20,
    last_n=2,
    learning_rate=1e-3,
    batch_size=32,
    description="a smoke test of the harness: Lift-10 and Can-30; Original, L2D (oracle), AWE, S2I; "
    "seeds 1 and 42; BC-RNN 3000 iterations of batch 32 at lr 1e-3; 20 start states at 1k, 2k, 3k; last 2",
)

_FULL = Profile(
    name="full",
    settings=tuple(SETTINGS),
    methods=ALL_METHODS,
    seeds=PAPER_SEEDS,
    iterations=200_000,
    checkpoint_every=10_000,
    episodes=50,
    last_n=10,
    learning_rate=1e-4,
    workers=16,
    description="the paper's protocol: six settings, five seeds, every method and ablation, "
    "200k iterations (2000 epochs x 100), a checkpoint every 10k, 50 start states, last 10",
)

PROFILES: dict[str, Profile] = {
    "quick": _QUICK,
    # The decisive comparison: the paper's 5 seeds x 50 start states on the two settings at
    # robomimic's horizon, 8 checkpoints over the second half of training (best and last-8 mean).
    # Can-30 runs the same at 48k iterations, a checkpoint every 3k (--iterations, --checkpoint-every).
    "decisive": replace(
        _QUICK,
        name="decisive",
        methods=("original", "s2i", "s2i_target", "demo_discard", "l2d_oracle"),
        seeds=PAPER_SEEDS,
        iterations=16_000,
        checkpoint_every=1000,
        episodes=50,
        last_n=8,
        early_episodes=0,
        description="Lift-10 and Can-30; Original, S2I (speed and target relabeling), demo-level selection with "
        "S2I's selector, L2D (oracle) (more with --methods); the paper's 5 seeds; BC-RNN 16k iterations of batch 32 "
        "at lr 1e-3; 50 start states at each of the last 8 checkpoints (9k-16k), horizon 400; best and last-8 mean",
    ),
    # Diffusion Policy on the quick grid: its own (CPU-sized) network, optimizer settings and checkpoints.
    "quick-dp": replace(
        _QUICK,
        name="quick-dp",
        checkpoint_every=1500,
        learning_rate=1e-4,
        batch_size=64,
        policy="diffusion",
        policy_options={"down_dims": (32, 64, 128), "step_embed_dim": 128, "sampler": "ddim",
                        "inference_steps": 10, "warmup_steps": 100},
        description="about 80 min on a 2-core CPU (estimated): state-based Diffusion Policy on absolute actions, CPU-sized: Lift-10 and Can-30; Original, "
        "L2D (oracle), AWE, S2I; seeds 1 and 42; 3000 iterations of batch 64 at lr 1e-4; U-Net (32, 64, 128), "
        "10 DDIM steps; 20 start states at 1.5k and 3k; last 2",
    ),
    "full": _FULL,
    "full-dp": replace(
        _FULL,
        name="full-dp",
        methods=("original", "l2d_oracle", "pubc", "awe", "s2i"),
        iterations=100_000,
        checkpoint_every=5_000,
        batch_size=256,
        policy="diffusion",
        description="the paper's Diffusion Policy table (Tab. V): six settings, five seeds, DP's own hyper-parameters "
        "(U-Net 256/512/1024, 100 DDPM steps, batch 256); 100k iterations (the paper counts 2000 epochs, "
        "whose length varies with the dataset; a fixed iteration count keeps methods comparable), "
        "a checkpoint every 5k, 50 start states, last 10",
    ),
}


def get_profile(name: str, **overrides: object) -> Profile:
    """A named profile with some fields replaced (None values are ignored)."""
    if name not in PROFILES:
        raise ConfigError(f"unknown profile {name!r}; choose from {', '.join(PROFILES)}")
    return replace(PROFILES[name], **{k: v for k, v in overrides.items() if v is not None})


# --------------------------------------------------------------------------------------------
# Data


@dataclass(frozen=True)
class DataSource:
    """A setting's inputs: the mixed dataset and the expert reference set."""

    mixed: Path
    expert: Path


def _log(msg: str) -> None:
    print(time.strftime("%H:%M:%S"), msg, flush=True)


def prepare_setting(
    setting: str, profile: Profile, out: Path, source: DataSource | None = None, progress: bool = True
) -> dict[str, MethodResult]:
    """Make (or reuse) a setting's mixed data, its S2I annotation and every method's training set."""
    d = out / "data" / setting
    d.mkdir(parents=True, exist_ok=True)
    if source is None:
        mixed, expert = d / "mixed.hdf5", d / "mixed_expert.hdf5"
        if not (mixed.exists() and expert.exists()):
            from s2i_eval.sim import generate_dataset

            _log(f"{setting}: generating the mixed dataset and {profile.expert_demos} expert demos (s2i sim)")
            generate_dataset(
                None, subset=setting, seed=profile.data_seed, out=mixed, expert_demos=profile.expert_demos,
                expert_out=expert, workers=min(2, profile.workers), overwrite=True, progress=progress,
            )
        from s2i_eval.sim.generate import check_reference_set

        check_reference_set(expert, f"{setting}: {d}")
    else:
        mixed, expert = Path(source.mixed), Path(source.expert)
        for p in (mixed, expert):
            if not p.exists():
                raise DataError(f"{setting}: dataset {p} does not exist")
    if profile.action_space == "absolute":
        d, mixed, expert = _absolute_copies(setting, d, mixed, expert)
    kinds = {method_spec(m).annotation for m in profile.methods if method_spec(m).needs_annotation}
    annotated = {}
    for kind in sorted(kinds):
        if not (d / ANNOTATIONS[kind]).exists():
            _log(f"{setting}: making the S2I annotation {kind!r} (segment, select, optimize)")
        annotated[kind] = ensure_annotation(kind, d, mixed, expert, profile.data_seed, profile.action_space, progress)
    results = {}
    for m in profile.methods:
        path, meta = d / f"{m}.hdf5", d / f"{m}.json"
        if path.exists() and meta.exists():
            res = MethodResult(**json.loads(meta.read_text()))
            results[m] = res if res.digest else replace(res, digest=training_digest(path))
            continue
        res = apply_method(m, mixed, path, annotated.get(method_spec(m).annotation), action_type=profile.action_space,
                           expert=expert)
        with atomic_path(meta) as tmp:
            tmp.write_text(json.dumps(res.to_dict(), indent=1))
        _log(f"{setting}: {m}: {res.demos_out} demos, {res.steps_out} steps, utilization {100 * res.utilization:.1f}%")
        results[m] = res
    return results


def _absolute_copies(setting: str, d: Path, mixed: Path, expert: Path) -> tuple[Path, Path, Path]:
    """``d/abs/`` with absolute-action copies of the mixed and expert data (made once)."""
    from s2i_eval.bench.absolute import dataset_frame_offset, to_absolute_dataset

    d_abs = d / "abs"
    d_abs.mkdir(exist_ok=True)
    out = d_abs / "mixed.hdf5", d_abs / "mixed_expert.hdf5"
    if not all(p.exists() for p in out):
        _log(f"{setting}: converting the data to absolute actions (target poses)")
        offset = dataset_frame_offset(mixed)
        for src, dst in zip((mixed, expert), out):
            to_absolute_dataset(src, dst, offset)
    return d_abs, out[0], out[1]


# --------------------------------------------------------------------------------------------
# Cells


@dataclass(frozen=True)
class Cell:
    setting: str
    method: str
    seed: int

    @property
    def label(self) -> str:
        return f"{self.setting} {self.method} seed {self.seed}"

    def path(self, out: Path) -> Path:
        return out / "cells" / self.setting / self.method / f"seed_{self.seed}.json"


@dataclass(frozen=True)
class CellJob:
    """Everything a worker process needs to run one cell (picklable)."""

    cell: Cell
    dataset: str
    result_path: str
    profile: Profile
    utilization: float
    digest: str = ""


def run_cell(job: CellJob) -> dict:
    """Train, evaluate every checkpoint, write the cell's JSON; return it. On one torch thread
    wherever it runs: CPU kernels sum gradients per thread, so another count (``--workers 1`` runs
    cells in-process) would train another policy from the same seed."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _run_cell(job)
    finally:
        torch.set_num_threads(threads)


def _run_cell(job: CellJob) -> dict:
    import torch

    from s2i_eval.bench import rollout

    cell, prof = job.cell, job.profile
    setting = SETTINGS[cell.setting]
    env = rollout.make_env(rollout.read_env_args(Path(job.dataset)), prof.action_space)
    trainer = prof.trainer()
    partial = Path(job.result_path).with_suffix(".partial")
    resumable = getattr(trainer, "resumable", False)
    checkpoints, t_train, t_eval = _partial_cell(partial, job) if resumable else ([], 0.0, 0.0)
    t0 = time.perf_counter()
    for it, policy in trainer.train(Path(job.dataset), cell.seed, **({"state": partial} if resumable else {})):
        t1 = time.perf_counter()
        t_train += t1 - t0
        episodes = prof.episodes_at(it)  # 0: trained through, not evaluated (before the last-N window)
        if episodes:
            rng_state = torch.get_rng_state()  # rollouts reseed torch per episode; training must not notice
            res = rollout.evaluate(env, policy, cell.seed, episodes, setting.horizon)
            torch.set_rng_state(rng_state)
            sr = sum(r.success for r in res) / len(res)
            checkpoints.append({
                "iteration": it, "success_rate": sr, "successes": int(sum(r.success for r in res)),
                "episodes": len(res), "mean_steps": float(sum(r.steps for r in res) / len(res)),
                "success": [bool(r.success) for r in res], "steps": [int(r.steps) for r in res],
            })
        t0 = time.perf_counter()
        t_eval += t0 - t1
        if episodes:
            _log(f"  {cell.label}: iteration {it}: success {sr:.2f} (train {t_train:.0f} s, eval {t_eval:.0f} s)")
        if resumable:
            partial.mkdir(parents=True, exist_ok=True)
            with atomic_path(partial / "checkpoints.json") as tmp:
                tmp.write_text(json.dumps({"digest": job.digest, "checkpoints": checkpoints,
                                           "train_s": t_train, "eval_s": t_eval}))
    env.close()
    record = {
        **asdict(cell), "policy": prof.policy, "fingerprint": prof.fingerprint(), "utilization": job.utilization,
        "data_digest": job.digest, "checkpoints": checkpoints, "train_s": round(t_train, 1), "eval_s": round(t_eval, 1),
        "horizon": setting.horizon, "machine": machine(), "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    with atomic_path(Path(job.result_path)) as tmp:
        tmp.write_text(json.dumps(record, indent=1))
    if partial.is_dir():
        shutil.rmtree(partial)
    return record


def _partial_cell(partial: Path, job: CellJob) -> tuple[list[dict], float, float]:
    """The evaluated checkpoints of a stopped cell, up to its resumable trainer's last saved state."""
    from s2i_eval.bench.policies import TRAIN_STATE

    path = partial / "checkpoints.json"
    if not (path.exists() and (partial / TRAIN_STATE).exists()):
        return [], 0.0, 0.0
    rec = json.loads(path.read_text())
    if rec.get("digest") != job.digest:
        raise ConfigError(f"{partial} belongs to a run on other training data; remove it to run {job.cell.label} afresh")
    import torch

    saved_at = torch.load(partial / TRAIN_STATE, weights_only=False)["iteration"]
    _log(f"  {job.cell.label}: resuming after iteration {saved_at}")
    done = [c for c in rec["checkpoints"] if c["iteration"] <= saved_at]
    return done, float(rec["train_s"]), float(rec["eval_s"])


def _worker_init() -> None:
    # A worker must not outlive a killed benchmark (it would go on training an orphaned cell):
    # on Linux, ask the kernel to end it with its parent.
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    # One core per worker: torch's and BLAS's own thread pools would fight over the 2 cores.
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
    import logging

    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)


def load_cell(path: Path, fingerprint: str, digest: str = "") -> dict | None:
    """A finished cell's record, or None; raises if it was made under another configuration or,
    when both ``digest`` and the record's ``data_digest`` are known, on other training data."""
    if not path.exists():
        return None
    rec = json.loads(path.read_text())
    if rec.get("fingerprint") != fingerprint:
        raise ConfigError(
            f"{path} was computed with another profile configuration (fingerprint {rec.get('fingerprint')} != "
            f"{fingerprint}); use a new output folder or remove the old cells"
        )
    if digest and rec.get("data_digest") and rec["data_digest"] != digest:
        raise ConfigError(
            f"{path} was trained on other data than this method writes now (digest {rec['data_digest']} != {digest}: "
            "the data, or a default of the method, changed since); use a new output folder or remove the old cells"
        )
    return rec


def check_profile_file(out: Path, profile: Profile) -> None:
    """Record the profile in ``OUT/profile.json``; refuse to mix configurations in one folder."""
    path = out / "profile.json"
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("fingerprint") != profile.fingerprint():
            raise ConfigError(
                f"{out} holds results of another configuration ({old.get('name')}, fingerprint "
                f"{old.get('fingerprint')}); choose a new output folder"
            )
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps({**profile.to_dict(), "fingerprint": profile.fingerprint()}, indent=1))


def run_profile(
    profile: Profile,
    out: Path,
    sources: Mapping[str, DataSource] | None = None,
    progress: bool = True,
    on_cell: Callable[[dict], None] | None = None,
    runner: Callable[[CellJob], dict] = run_cell,
) -> list[dict]:
    """Run (or resume) every cell of ``profile`` into ``out``; return all cell records.

    With ``profile.workers == 1`` cells run in this process (and ``runner`` may be any callable,
    e.g. a stub in tests); otherwise in a pool of spawned worker processes running ``runner``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    check_profile_file(out, profile)
    t_start = time.perf_counter()
    prepared = {s: prepare_setting(s, profile, out, (sources or {}).get(s), progress) for s in profile.settings}
    _log(f"data ready in {time.perf_counter() - t_start:.0f} s")
    fp = profile.fingerprint()
    records, jobs = [], []
    for cell in profile.cells():
        res = prepared[cell.setting][cell.method]
        rec = load_cell(cell.path(out), fp, res.digest)
        if rec is not None:
            records.append(rec)
            continue
        jobs.append(CellJob(cell, res.path, str(cell.path(out)), profile, res.utilization, res.digest))
        cell.path(out).parent.mkdir(parents=True, exist_ok=True)
    _log(f"{len(records)} cells already finished, {len(jobs)} to run on {profile.workers} worker(s)")
    if not jobs:
        return records
    t_cells = time.perf_counter()
    done = 0

    def finished(job: CellJob, rec: dict) -> None:
        nonlocal done
        records.append(rec)
        done += 1
        elapsed = time.perf_counter() - t_cells
        eta = elapsed / done * (len(jobs) - done)
        srs = [c["success_rate"] for c in rec["checkpoints"]]
        _log(f"[{done}/{len(jobs)}] {job.cell.label}: best {max(srs):.2f}, last {srs[-1]:.2f} "
             f"(elapsed {elapsed / 60:.1f} min, ETA {eta / 60:.1f} min)")
        if on_cell is not None:
            on_cell(rec)

    run_jobs(jobs, profile.workers, finished, runner)
    return records


def run_jobs(
    jobs: list[CellJob], workers: int, finished: Callable[[CellJob, dict], None],
    runner: Callable[[CellJob], dict] = run_cell,
) -> None:
    """Run ``jobs`` in ``workers`` spawned processes (in-process when 1), calling ``finished(job, record)``
    as each ends; a failure or SIGTERM cancels the cells not started and ends the running ones."""
    if workers == 1:
        for job in jobs:
            finished(job, runner(job))
        return
    ctx = multiprocessing.get_context("spawn")  # fork after torch/MuJoCo initialisation is unsafe
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx, initializer=_worker_init) as pool:
        pending = {pool.submit(runner, j): j for j in jobs}
        try:
            while pending:
                ready, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in ready:
                    finished(pending.pop(fut), fut.result())
        except BaseException:
            for fut in pending:
                fut.cancel()
            for proc in list(pool._processes.values()):  # the pool's exit would wait hours for them
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def cell_records(out: Path) -> list[dict]:
    """Every finished cell under ``out`` (whatever the profile), for tables."""
    return [json.loads(p.read_text()) for p in sorted((Path(out) / "cells").glob("*/*/seed_*.json"))]


def parse_source(spec: str) -> tuple[str, DataSource]:
    """``SETTING=MIXED.hdf5:EXPERT.hdf5`` -> (setting, DataSource)."""
    if "=" not in spec or ":" not in spec.split("=", 1)[1]:
        raise ConfigError(f"--dataset must look like SETTING=MIXED.hdf5:EXPERT.hdf5, got {spec!r}")
    name, paths = spec.split("=", 1)
    mixed, expert = paths.rsplit(":", 1)
    if name not in SETTINGS:
        raise ConfigError(f"unknown setting {name!r} in --dataset; choose from {', '.join(SETTINGS)}")
    return name, DataSource(Path(mixed), Path(expert))
