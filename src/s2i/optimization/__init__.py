"""Trajectory optimization of low-quality segments (paper, section III-D): Algorithm 1 and action relabeling."""

from s2i.optimization.greedy import greedy_waypoints, relabel_sources
from s2i.optimization.relabel import (
    RELABEL_MODES,
    OptimizationConfig,
    guess_action_type,
    optimize_episode,
    relabel_actions,
    relabel_actions_speed,
    relabel_segment,
    resequenced,
    to_absolute_actions,
)

__all__ = [
    "RELABEL_MODES",
    "OptimizationConfig",
    "greedy_waypoints",
    "guess_action_type",
    "optimize_episode",
    "relabel_actions",
    "relabel_actions_speed",
    "relabel_segment",
    "relabel_sources",
    "resequenced",
    "to_absolute_actions",
]
