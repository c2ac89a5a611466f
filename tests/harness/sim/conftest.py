"""Fixtures for the simulation tests: one small generated dataset per task, shared by a module."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("robosuite")


@pytest.fixture(scope="session")
def lift_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 Lift demos (IDs 1-3, mixed levels) plus 1 expert demo, generated on 2 workers."""
    from s2i_eval.sim import generate_dataset

    out = tmp_path_factory.mktemp("lift") / "lift.hdf5"
    generate_dataset("lift", 3, seed=0, out=out, expert_demos=1, workers=2)
    return out
