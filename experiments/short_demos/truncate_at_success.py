"""Copy a generated set with every demo ending at its first successful step.

``s2i sim generate`` holds each demo for ``hold_steps`` (10) steps after the task first succeeds;
robomimic's human demos, and the held-out selection set, stop at the first success.
This script makes such a set from a generated one, for measuring selection on its short last
segments (``SelectionConfig.context_length``). From the repository root::

    python -m experiments.short_demos.truncate_at_success can_a.hdf5 can_a_short.hdf5

reads ``can_a.hdf5``, ``can_a.gt.hdf5``, ``can_a_expert.hdf5`` and ``can_a_expert.gt.hdf5`` and
writes the four ``can_a_short*`` files (demo ``k`` keeps steps ``0 .. s_k``, ``s_k`` its first
step with a positive reward; its ground truth is cut the same way). Inputs are only read.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import h5py
import numpy as np

from s2i.errors import DataError
from s2i.io.atomic import atomic_path


def _stem(path: Path) -> Path:
    return path.with_suffix("")


def success_lengths(data: Path) -> dict[str, int]:
    """Demo name -> length of the demo cut after its first step with a positive reward."""
    with h5py.File(data, "r") as f:
        out = {}
        for name, g in f["data"].items():
            won = np.flatnonzero(g["rewards"][()] > 0)
            if not len(won):
                raise DataError(f"{data}: {name} never succeeds (no positive reward); it cannot be cut at success")
            out[name] = int(won[0]) + 1
    return out


def _copy_cut(src: h5py.Group, dst: h5py.Group, length: int) -> None:
    for k, v in src.attrs.items():
        dst.attrs[k] = v
    for k, item in src.items():
        if isinstance(item, h5py.Group):
            _copy_cut(item, dst.create_group(k), length)
        elif k == "phase_boundaries":  # (P+1,) step offsets; those past the cut fall on it
            dst.create_dataset(k, data=np.minimum(item[()], length))
        elif item.ndim and item.shape[0] >= length and k != "phase_sequence":
            dst.create_dataset(k, data=item[:length])
        else:
            dst.create_dataset(k, data=item[()])


def truncate(data: Path, out: Path) -> dict[str, int]:
    """Write ``out`` (+ ``.gt``, ``_expert``, ``_expert.gt``) cut at success; returns steps kept per role."""
    roles = {role: Path(str(_stem(data)) + role + ".hdf5") for role in ("", "_expert")}
    missing = [str(p) for src in roles.values() for p in (src, src.with_suffix(".gt.hdf5")) if not p.is_file()]
    if missing:
        raise DataError(f"missing input(s) {missing}: `s2i sim generate` writes X.hdf5, X.gt.hdf5, "
                        "X_expert.hdf5 and X_expert.gt.hdf5 together")
    cuts = {role: success_lengths(src) for role, src in roles.items()}  # every check before any write
    kept = {}
    for role, src in roles.items():
        dst = Path(str(_stem(out)) + role + ".hdf5")
        lengths = cuts[role]
        with h5py.File(src, "r") as f, atomic_path(dst) as tmp, h5py.File(tmp, "w") as g:
            for k, v in f.attrs.items():
                g.attrs[k] = v
            g.create_group("data")
            for k, v in f["data"].attrs.items():
                g["data"].attrs[k] = v
            g["data"].attrs["total"] = int(sum(lengths.values()))
            g["data"].attrs["s2i_cut_at_success"] = json.dumps({"source": src.name})
            for name, demo in f["data"].items():
                d = g["data"].create_group(name)
                _copy_cut(demo, d, lengths[name])
                d.attrs["num_samples"] = lengths[name]
            if "mask" in f:
                f.copy("mask", g)
        with h5py.File(src.with_suffix(".gt.hdf5"), "r") as f, \
                atomic_path(dst.with_suffix(".gt.hdf5")) as tmp, h5py.File(tmp, "w") as g:
            for k, v in f.attrs.items():
                g.attrs[k] = v
            for name, demo in f.items():
                _copy_cut(demo, g.create_group(name), lengths[name])
        kept[role or "mixed"] = int(sum(lengths.values()))
    return kept


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", type=Path, help="a generated mixed set X.hdf5 (X.gt.hdf5, X_expert.hdf5 beside it)")
    ap.add_argument("out", type=Path, help="where to write the cut copy (Y.hdf5 and its three companions)")
    args = ap.parse_args(argv)
    if _stem(args.out).resolve() == _stem(args.data).resolve():
        raise SystemExit("out must differ from data: this script never overwrites its input")
    print(json.dumps(truncate(args.data, args.out)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
