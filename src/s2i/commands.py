"""The library functions behind ``s2i inspect``, ``s2i segment`` and ``s2i optimize``.

Each takes paths and configurations and returns a small report (a dict) that the CLI prints;
``segment`` and ``optimize`` stream the dataset (one episode read, annotated and written at a
time, :func:`s2i.pipeline.annotate`) into a new dataset that appears atomically. ``s2i run`` is
:func:`s2i.pipeline.run`.
"""

from __future__ import annotations

import shlex
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from s2i.annotate import EpisodeWork, RunConfig, Tally, action_type_of, pose_parts
from s2i.engine import Engine
from s2i.episode import Episode, KeyMap, float_actions
from s2i.errors import ConfigError, DataError
from s2i.formats import DatasetReader, get_format, open_dataset
from s2i.outputs import claim_dataset_output
from s2i.pipeline import annotate


def segment_dataset(
    data: Path | str,
    out: Path | str,
    config: RunConfig = RunConfig(optimize="none"),
    format: str | None = None,
    keys: KeyMap = KeyMap(),
    demos: str | Sequence[str] | None = None,
    overwrite: bool = False,
    workers: int | None = 1,
    engine: str = "local",
    ray_address: str | None = None,
    progress: bool = False,
) -> dict:
    """Split every demo of ``data`` into segments at keyframes (section III-B); write a new
    dataset ``out`` with the boundaries (``config.optimize`` is ignored: nothing is optimized).
    ``workers``, ``engine`` and ``ray_address`` say where the per-episode work runs
    (:class:`s2i.engine.Engine`); the output is the same wherever.

    Returns:
        ``{"output", "demos", "segments", "workers"}``.
    """
    config = RunConfig(segmentation=config.segmentation, optimize="none")
    eng = Engine(workers, engine, ray_address)
    fmt = get_format(format, data)
    with claim_dataset_output(out, fmt, (data,), overwrite) as out, open_dataset(data, fmt.name, keys) as r:
        names = r.resolve_names(demos)
        eng = eng.resolved(len(names))
        pose = pose_parts(r.load(names[0])) if names else None
        work = EpisodeWork(
            str(Path(data).resolve()), fmt.name, keys, "segment", config, first=names[0] if names else "", pose=pose
        )
        tally = Tally(config.optimize)
        stream = _tallied(annotate(work, names, eng, r, description="segment", progress=progress), tally)
        fmt.write(r, out, stream, {"command": "segment", "config": config.to_dict()})
    return {"output": str(out), "demos": tally.demos, "segments": tally.segments, "workers": eng.workers}


def optimize_dataset(
    data: Path | str,
    out: Path | str,
    config: RunConfig,
    format: str | None = None,
    keys: KeyMap = KeyMap(),
    demos: str | Sequence[str] | None = None,
    only_low: bool = False,
    overwrite: bool = False,
    workers: int | None = 1,
    engine: str = "local",
    ray_address: str | None = None,
    progress: bool = False,
) -> dict:
    """Optimize segments with Algorithm 1 and relabel their actions (section III-D).

    Segments come from an earlier ``segment``/``run`` annotation when ``data`` has one, else they
    are computed here. ``only_low`` optimizes only the segments such an annotation marked low
    (``config.optimize`` is set from it). Each demo is read once, validated as it is read (its
    action width must match the first demo's); a bad demo stops the command with nothing written.

    Returns:
        ``{"output", "demos", "optimized_segments", "action_type", "kept", "steps", "utilization",
        "workers"}``.
    """
    config = RunConfig(
        segmentation=config.segmentation, optimization=config.optimization, optimize="low" if only_low else "all"
    )
    eng = Engine(workers, engine, ray_address)
    fmt = get_format(format, data)
    with claim_dataset_output(out, fmt, (data,), overwrite) as out, open_dataset(data, fmt.name, keys) as r:
        names = r.resolve_names(demos)
        if not names:
            raise DataError(f"{r.path}: no episodes selected; check --demos")
        first = r.load(names[0])
        width = first.actions.shape[1]
        config.optimization.check_action_width(width, f"{r.path}: {names[0]}")
        kind = action_type_of(first, config.optimization)
        pose = pose_parts(first)
        del first
        eng = eng.resolved(len(names))
        work = EpisodeWork(
            str(Path(data).resolve()),
            fmt.name,
            keys,
            "optimize",
            config,
            kind,
            width,
            names[0],
            only_low=only_low,
            pose=pose,
        )
        tally = Tally(config.optimize)
        stream = _tallied(annotate(work, names, eng, r, description="optimize", progress=progress), tally)
        fmt.write(r, out, stream, {"command": "optimize", "action_type": kind, "config": config.to_dict()})
    return {
        "output": str(out),
        "demos": tally.demos,
        "optimized_segments": tally.optimized_segments,
        "action_type": kind,
        "kept": tally.kept,
        "steps": tally.steps,
        "utilization": tally.utilization,
        "workers": eng.workers,
    }


def _tallied(stream, tally: Tally):
    for name, ann in stream:
        tally.add(ann)
        yield name, ann


def inspect_dataset(data: Path | str, format: str | None = None, keys: KeyMap = KeyMap()) -> dict:
    """Describe a dataset: demos, lengths, keys, masks, action range and type guess.

    For a dataset whose pose ``keys`` do not find (the defaults are robomimic's names) and
    whose format guesses key specs from its feature names (LeRobot,
    :meth:`~s2i.formats.DatasetReader.propose_keys`), the description is made from the actions
    alone, and the guessed specs are proposed (``proposed_keys``, ``proposed_options``). Each
    demo is read once (the first twice); only running statistics are kept.
    """
    with open_dataset(data, format, keys) as r:
        proposed: dict[str, str]
        pose_error, proposed, proposed_error, first = None, {}, None, None
        try:
            first = r.load(r.names[0])
        except DataError as exc:
            specs = r.propose_keys()
            if specs is None:
                raise
            # Describe from the actions, and try the specs the feature names suggest.
            pose_error = str(exc)
            proposed, first, proposed_error = _proposed_keys(r, specs, format, keys)
        n = steps = annotated = 0
        shortest, longest = None, 0
        lo = hi = None
        for name in r.names:
            if pose_error is None:
                ep = r.load(name)
                length, actions = ep.length, ep.actions
            else:
                actions = float_actions(r.original_actions(name), f"{data}: {name}")
                length = len(actions)
            if lo is None or hi is None:  # both are None until the first episode
                lo, hi, width, first_name = actions.min(0), actions.max(0), actions.shape[1], name
            elif actions.shape[1] != width:
                raise DataError(
                    f"{data}: {name} has actions of width {actions.shape[1]}, {first_name} of width "
                    f"{width}; every episode of a dataset must have the same action dimensions"
                )
            n, steps = n + 1, steps + length
            shortest, longest = length if shortest is None else min(shortest, length), max(longest, length)
            lo, hi = np.minimum(lo, actions.min(0)), np.maximum(hi, actions.max(0))
            annotated += r.annotation(name) is not None
        if shortest is None or lo is None or hi is None:  # r.names[0] was read above: never
            raise DataError(f"{data}: no episodes")
        if first is not None:
            from s2i.optimization import guess_action_type

            guess = guess_action_type(first.actions, first.eef_pos)
            guess += "" if pose_error is None else " (with the proposed keys)"
        else:
            guess = "unknown (no end-effector position)"
        own = r.describe()
        info = {
            "path": str(data),
            "format": get_format(format, data).name,
            "demos": len(r),
            "steps": int(steps),
            "length": {"min": int(shortest), "mean": steps / n, "max": int(longest)},
            "action_dim": int(width),
            "action_min": np.round(lo, 3).tolist(),
            "action_max": np.round(hi, 3).tolist(),
            "action_type_guess": guess,
            "obs_keys": own.pop("obs_keys", []),
            "masks": {k: len(v) for k, v in r.masks.items()},
            "s2i_annotated_demos": annotated,
        }
        info.update(own)
        if pose_error is not None:
            info["pose_keys_error"] = pose_error
            info["proposed_keys"] = proposed
            info["proposed_options"] = _as_options(proposed)
            if proposed_error:
                info["proposed_keys_error"] = proposed_error
    return info


def _proposed_keys(
    r: DatasetReader, specs: dict[str, str], format: str | None, keys: KeyMap
) -> tuple[dict[str, str], Episode | None, str | None]:
    """Key specs guessed from a dataset's feature names (``r.propose_keys()``), tried on its first episode.

    Returns the proposed specs (``eef_pos``/``eef_quat``/``gripper``), the first episode loaded
    with them (None when no position was found or it does not load) and why it did not load.
    """
    if "eef_pos" not in specs:
        return specs, None, "no end-effector position among the feature names; name one with --eef-pos-key"
    trial = KeyMap(
        eef_pos=specs["eef_pos"],
        eef_quat=specs.get("eef_quat", keys.eef_quat) or None,
        gripper=specs.get("gripper", keys.gripper) or None,
    )
    try:
        with open_dataset(r.path, get_format(format, r.path).name, trial) as guessed:
            return specs, guessed.load(guessed.names[0]), None
    except (DataError, ConfigError) as exc:
        return specs, None, str(exc)


def _as_options(specs: dict[str, str]) -> str:
    """``--eef-pos-key 'observation.state[x,y,z]' ...`` for the proposed specs."""
    flags = {"eef_pos": "--eef-pos-key", "eef_quat": "--eef-quat-key", "gripper": "--gripper-key"}
    return " ".join(f"{flags[k]} {shlex.quote(v)}" for k, v in specs.items())


__all__ = ["inspect_dataset", "segment_dataset", "optimize_dataset"]
