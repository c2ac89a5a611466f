"""The S2I annotations that the benchmark's S2I family trains on, one per kind, made once per setting.

An annotation is what the S2I family reads of an ``s2i run`` output of the mixed set: every
demo's segment boundaries, labels and vote scores, with the run's record (its settings, action
type and any labels given). It is kept *pinned*: a small JSON file (:func:`pin`), so that a
grid on another machine, whose selector may flip a label, trains on the same labels without the
copy of the dataset that the run wrote. Kinds (:data:`ANNOTATIONS`):

- ``"s2i"``: S2I as shipped, on the expert demos alone;
- ``"labels10"``: S2I after 10 labels given in two rounds of 5, a careful
  simulated user answering S2I's own queries from the simulator's truth (the 20 % rule;
  :mod:`s2i_eval.simuser`): the documented workflow with labels.

Every kind runs with :func:`s2i_run_config` (s2i's defaults, selection seeded with the data seed),
and :func:`check_annotation` refuses to reuse one made with other settings.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from s2i.episode import Annotation
from s2i.errors import ConfigError, DataError
from s2i.formats.robomimic import RobomimicReader
from s2i.io import atomic_path
from s2i.optimization import OptimizationConfig

#: Labels of the labeled annotation, asked in rounds of this many.
LABEL_BUDGET, LABEL_ROUND = 10, 5

#: Settings that act on a person's labels alone: an annotation made without labels is the same
#: whatever they are.
LABELS_ONLY = ("selection.label_views",)

#: Kind -> the pinned annotation's file name in a setting's data folder.
ANNOTATIONS = {"s2i": "s2i_annotation.json", "labels10": "s2i_labels10_annotation.json"}
#: Kind -> the ``s2i run`` output that grids kept before annotations were pinned (read, then pinned).
ANNOTATED = {"s2i": "s2i_annotated.hdf5", "labels10": "s2i_labels10_annotated.hdf5"}


def pin(annotated: Path, out: Path) -> Path:
    """Write (atomically) the pinned annotation of the ``s2i run`` output ``annotated`` to ``out``:
    ``{"s2i": run record, "demos": {name: {"boundaries", "quality", "score"}}}``, scores exact
    (float32 through float64), None where a segment was not scored."""
    anns, meta = _read_annotated(Path(annotated))
    demos = {
        n: {"boundaries": a.boundaries.tolist(), "quality": a.quality.tolist(),
            "score": [None if np.isnan(x) else float(x) for x in a.score]}
        for n, a in anns.items()
    }
    with atomic_path(Path(out)) as tmp:
        tmp.write_text(json.dumps({"s2i": meta, "demos": demos}, separators=(",", ":")) + "\n")
    return Path(out)


def _read_annotated(annotated: Path) -> tuple[dict[str, Annotation], dict]:
    """Per demo (boundaries, quality, score) and the run record, of an annotated HDF5 or a pinned JSON."""
    if annotated.suffix == ".json":
        try:
            rec = json.loads(annotated.read_text())
            anns = {
                n: Annotation(np.asarray(d["boundaries"], dtype=np.int64), np.asarray(d["quality"], dtype=np.int8),
                              np.array([np.nan if x is None else x for x in d["score"]], dtype=np.float32))
                for n, d in rec["demos"].items()
            }
        except (ValueError, KeyError, TypeError) as exc:
            raise DataError(f"{annotated} is not a pinned S2I annotation ({exc}); remove it to make it again") from None
        return anns, rec["s2i"]
    with RobomimicReader(annotated) as r:
        anns = {}
        for n in r.names:
            a = r.annotation(n)
            if a is None:
                raise DataError(f"{annotated}: demo {n} has no S2I annotation; is it an `s2i run` output?")
            anns[n] = a
        return anns, r.s2i_metadata


def annotations_of(annotated: Path) -> tuple[dict[str, Annotation], OptimizationConfig, str]:
    """Boundaries + labels per demo of an S2I output (annotated HDF5 or pinned JSON), with the
    optimization config it ran with."""
    anns, meta = _read_annotated(Path(annotated))
    opt = meta.get("config", {}).get("optimization", {})
    fields = {**OptimizationConfig.BEFORE_ADDED,
              **{k: tuple(v) if isinstance(v, list) else v for k, v in opt.items() if k in OptimizationConfig.__dataclass_fields__}}
    if fields.get("relabel_mode") == "none":  # the family's *_norelabel methods are the no-relabel variants
        fields["relabel_mode"] = "target"
    if not opt.get("relabel", True):  # recorded before relabel_mode "none" replaced relabel=False
        fields["relabel_mode"] = "target"
    return anns, OptimizationConfig(**fields), str(meta.get("action_type", "auto"))


_MISSING = object()


def _changes(old: object, new: object, before: object = _MISSING, removed: object = _MISSING, key: str = "",
             ignore: tuple[str, ...] = ()) -> list[str]:
    """The settings that differ between a recorded config ``old`` and ``new``, as ``"key old -> new"``,
    leaving out the dotted keys in ``ignore``.

    A key the record lacks is an option added to s2i after the record was made; ``before`` holds
    the value each option has that reproduces s2i before it existed, and the record counts as made
    with that value. A key only the record has is an option s2i has since removed; ``removed``
    holds the value that had it switched off, which is no change.
    """
    if isinstance(old, dict) and isinstance(new, dict):
        b = before if isinstance(before, dict) else {}
        r = removed if isinstance(removed, dict) else {}
        keys = ((k, f"{key}.{k}" if key else str(k)) for k in sorted(set(old) | set(new), key=str))
        return [c for k, name in keys if name not in ignore
                for c in _changes(old.get(k, _MISSING), new.get(k, _MISSING), b.get(k, _MISSING), r.get(k, _MISSING),
                                  name, ignore)]
    if old is _MISSING and before is not _MISSING:
        return [] if new == before else [f"{key} {before!r} (not recorded) -> {new!r}"]
    if new is _MISSING and removed is not _MISSING:
        return [] if old == removed else [f"{key} {old!r} -> (removed from s2i)"]
    show = lambda v: None if v is _MISSING else v  # noqa: E731
    return [] if old == new else [f"{key} {show(old)!r} -> {show(new)!r}"]


def s2i_run_config(seed: int, action_type: str):
    """The benchmark's S2I configuration (a ``RunConfig``): s2i's defaults, selection seeded with the data seed."""
    from s2i.pipeline import RunConfig
    from s2i.selection import SelectionConfig

    return RunConfig(selection=SelectionConfig(seed=seed), optimization=OptimizationConfig(action_type=action_type))


def check_annotation(annotated: Path, config: Mapping[str, object]) -> None:
    """Refuse to reuse an S2I annotation made with other settings than ``config`` (a
    ``RunConfig.to_dict()``): a changed default of s2i must not leave a grid on the old labels."""
    record = _read_annotated(Path(annotated))[1]
    made = record.get("config")
    from s2i.pipeline import RunConfig
    from s2i.selection import SelectionConfig

    def as_recorded(c: object) -> object:  # through JSON, as the record was: tuples become lists
        return json.loads(json.dumps(c))

    before = RunConfig(selection=SelectionConfig(**SelectionConfig.BEFORE_ADDED),
                       optimization=OptimizationConfig(**OptimizationConfig.BEFORE_ADDED)).to_dict()
    removed = {"selection": dict(SelectionConfig.REMOVED), "optimization": dict(OptimizationConfig.REMOVED)}
    # made without labels, the options that act on labels alone did nothing
    ignore = () if record.get("labels") else LABELS_ONLY
    changes = _changes(made, as_recorded(config), as_recorded(before), removed, ignore=ignore)
    if changes:
        shown = "; ".join(changes[:4]) + ("; ..." if len(changes) > 4 else "")
        raise DataError(f"{annotated} was made with other S2I settings than this version's ({shown}); remove it and "
                        "the cells of the methods that use it to redo them, or use a new output folder")


def ensure_annotation(kind: str, folder: Path, mixed: Path, expert: Path, data_seed: int, action_space: str,
                      progress: bool = True) -> Path:
    """``folder``'s pinned annotation of ``kind``, checked against this version's settings: pinned
    from the ``s2i run`` output kept there before, else made (the output is not kept)."""
    if kind not in ANNOTATIONS:
        raise ConfigError(f"unknown annotation {kind!r}; choose from {', '.join(ANNOTATIONS)}")
    folder = Path(folder)
    pinned, made = folder / ANNOTATIONS[kind], folder / ANNOTATED[kind]
    config = s2i_run_config(data_seed, action_space)
    if pinned.exists():
        check_annotation(pinned, config.to_dict())
    elif made.exists():
        check_annotation(made, config.to_dict())
        pin(made, pinned)
    else:
        with tempfile.TemporaryDirectory(dir=folder, prefix=".annotation.") as tmp:
            out = Path(tmp) / "annotated.hdf5"
            if kind == "s2i":
                from s2i.pipeline import run

                run(mixed, out, expert=expert, config=config, report=False, progress=progress)
            else:
                from s2i_eval.simuser import SimulatedUser, labeled_annotation

                labeled_annotation(mixed, expert, out, config, LABEL_BUDGET, LABEL_ROUND, SimulatedUser(seed=data_seed))
            pin(out, pinned)
    return pinned
