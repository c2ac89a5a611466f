"""Mixed-quality demonstrations in simulation (robosuite 1.5): scripted experts, an MH-like
operator model, robomimic HDF5 output with per-step ground truth, replay checks.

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
from s2i_eval.sim.operators import KINDS, LEVELS
from s2i_eval.sim.subsets import SUBSETS, pool_assignment

_LAZY = {
    "generate_dataset": "s2i_eval.sim.generate",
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
    "KINDS", "LEVELS", "LOW_FRACTION", "SUBSETS", "DemoTruth", "GroundTruth", "ground_truth_path",
    "load_ground_truth", "pool_assignment", "segment_ground_truth", *_LAZY,
]
