"""Replay check: do a file's recorded actions reproduce its recorded path and success?

For each demo: rebuild the environment from the file's ``env_args``, load the demo's
``model_file``, set the simulator to ``states[0]``, step the recorded ``actions`` and compare the
grip-site path with ``obs/robot0_eef_pos`` and the final task success with the recorded one
(the last reward). MuJoCo is deterministic on one machine, so a faithful file replays to
~1e-9 m; the default tolerance of 1 mm leaves room for other CPUs / MuJoCo builds while still
catching any misalignment of states, actions and observations (one step of offset is ~5 mm).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import h5py
import numpy as np

from s2i.errors import DataError, FormatError
from s2i_eval.sim import env as E

#: Largest allowed distance (m) between the replayed and recorded grip-site positions.
EEF_TOLERANCE_M = 1e-3


@dataclass(frozen=True)
class ReplayDemo:
    """Replay result of one demo: ``max_eef_error_m`` over its steps; ``ok`` if within tolerance and same success."""

    name: str
    steps: int
    max_eef_error_m: float
    recorded_success: bool
    replayed_success: bool
    tolerance_m: float

    @property
    def ok(self) -> bool:
        return self.max_eef_error_m <= self.tolerance_m and self.recorded_success == self.replayed_success


@dataclass(frozen=True)
class ReplayReport:
    path: Path
    demos: list[ReplayDemo]

    @property
    def ok(self) -> bool:
        return all(d.ok for d in self.demos)

    @property
    def max_eef_error_m(self) -> float:
        return max((d.max_eef_error_m for d in self.demos), default=0.0)


def _task_of(env_name: str) -> str:
    for spec in E.TASKS.values():
        if spec.env_name == env_name:
            return spec.key
    raise FormatError(f"env_name {env_name!r} is not one of the generator's tasks ({', '.join(s.env_name for s in E.TASKS.values())})")


def replay_demo(env: Any, demo: h5py.Group, tolerance_m: float = EEF_TOLERANCE_M) -> ReplayDemo:
    """Replay one open demo group in ``env`` (built from the file's env_args)."""
    for key in ("states", "actions", "obs/robot0_eef_pos"):
        if key not in demo:
            raise DataError(f"{demo.name} has no {key!r}; cannot replay it")
    states, actions = demo["states"][()], demo["actions"][()]
    recorded = demo["obs/robot0_eef_pos"][()]
    env.reset()
    if "model_file" in demo.attrs:
        env.reset_from_xml_string(demo.attrs["model_file"])
    E.set_state(env, states[0])
    path = np.empty_like(recorded)
    for t, a in enumerate(actions):
        path[t] = E.eef_pos(env)
        env.step(a)
    err = float(np.max(np.linalg.norm(path - recorded, axis=1)))
    rewards = demo["rewards"][()] if "rewards" in demo else np.zeros(len(actions))
    return ReplayDemo(
        name=demo.name.rsplit("/", 1)[-1],
        steps=len(actions),
        max_eef_error_m=err,
        recorded_success=bool(rewards[-1] > 0),
        replayed_success=E.task_success(env),
        tolerance_m=tolerance_m,
    )


def replay_dataset(
    path: Path | str,
    demos: Sequence[str] | None = None,
    tolerance_m: float = EEF_TOLERANCE_M,
) -> ReplayReport:
    """Replay ``demos`` (default all) of a generated (or any robosuite-1.5 robomimic) file."""
    path = Path(path)
    if not h5py.is_hdf5(path):
        raise FormatError(f"{path} is not an HDF5 file")
    with h5py.File(path, "r") as f:
        if "data" not in f or "env_args" not in f["data"].attrs:
            raise DataError(f"{path}: no data/env_args; not a robomimic dataset")
        args = json.loads(f["data"].attrs["env_args"])
        task = _task_of(args["env_name"])
        kwargs = dict(args["env_kwargs"])
        # Rendering does not change the physics; replay without it (much faster on a CPU).
        kwargs.update(has_offscreen_renderer=False, use_camera_obs=False)
        env = E.make_env(task, kwargs=kwargs)
        names = list(demos) if demos else sorted(f["data"].keys(), key=lambda n: int(n.rsplit("_", 1)[1]))
        missing = [n for n in names if n not in f["data"]]
        if missing:
            raise DataError(f"{path}: no demo named {', '.join(missing[:5])}")
        results = [replay_demo(env, f["data"][n], tolerance_m) for n in names]
    env.close()
    return ReplayReport(path, results)
