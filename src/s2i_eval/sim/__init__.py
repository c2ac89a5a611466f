"""Mixed-quality demonstrations in simulation (robosuite 1.5): scripted experts, MH-like
operator families (A, the default; B and C, held out to test selection), robomimic HDF5 output
with per-step ground truth, replay checks.

``KINDS`` are family A's mistake kinds; each family's are its :attr:`Family.kinds`
(:data:`s2i_eval.sim.generate.FAMILIES`). ``LEVELS`` are every family's.

Ground-truth helpers import without robosuite; generation and replay import it lazily.
"""

from __future__ import annotations

from typing import Any

from s2i_eval.sim.hdf5 import (
    LOW_FRACTION,
    DemoTruth,
    GroundTruth,
    ground_truth_path,
    load_ground_truth,
    segment_ground_truth,
)
from s2i_eval.sim.families import EXPERT_LEVEL, LEVELS
from s2i_eval.sim.family_a import KINDS
from s2i_eval.sim.subsets import SUBSETS, pool_assignment

_LAZY = {
    "generate_dataset": "s2i_eval.sim.generate",
    "FAMILIES": "s2i_eval.sim.generate",
    "GenerationSummary": "s2i_eval.sim.generate",
    "replay_dataset": "s2i_eval.sim.replay",
    "replay_demo": "s2i_eval.sim.replay",
    "ReplayReport": "s2i_eval.sim.replay",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 's2i_eval.sim' has no attribute {name!r}")


__all__ = [
    "EXPERT_LEVEL", "KINDS", "LEVELS", "LOW_FRACTION", "SUBSETS", "DemoTruth", "GroundTruth", "ground_truth_path",
    "load_ground_truth", "pool_assignment", "segment_ground_truth", *_LAZY,
]
