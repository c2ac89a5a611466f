"""Tiny synthetic demos and a fast selection configuration for the selection tests (imported by them)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from s2i.episode import Episode, Segment
from s2i.segmentation import segment_episode, segments_of
from s2i.selection import SelectionConfig
from s2i_eval.testing.demos import make_demo

torch.set_num_threads(2)


def tiny_config(**kw) -> SelectionConfig:
    """A config that trains in a second or two: few samples, small images, one epoch."""
    base = dict(n_positive_per_demo=24, n_negative_per_demo=24, image_size=32, epochs=1, batch_size=16,
                embedding_dim=32, k=8, seed=0)
    base.update(kw)
    return SelectionConfig(**base)


def expert_segments(n_demos: int = 2, seed: int = 0, task: str = "lift") -> list[Segment]:
    rng = np.random.default_rng(seed)
    segs: list[Segment] = []
    for i in range(n_demos):
        ep = make_demo(task, rng, f"expert_{i}").episode
        segs += segments_of(ep, segment_episode(ep))
    return segs


def image_episode(name: str = "img", t: int = 30, size: int = 48, seed: int = 0) -> Episode:
    """An episode with a random-walk path and one camera key whose frames carry a gradient."""
    rng = np.random.default_rng(seed)
    eef = np.cumsum(rng.normal(scale=0.01, size=(t, 3)), axis=0) + [0.0, 0.0, 1.0]
    frames = np.zeros((t, size, size, 3), dtype=np.uint8)
    frames[..., 0] = np.linspace(0, 255, t, dtype=np.uint8)[:, None, None]
    frames[..., 1] = 128
    return Episode(name=name, actions=np.zeros((t, 7)), eef_pos=eef, images={"agentview_image": frames})


@pytest.fixture
def experts() -> list[Segment]:
    return expert_segments()
