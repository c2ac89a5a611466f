"""OptimizationConfig accepts the documented ranges and names what is wrong otherwise."""

from __future__ import annotations

import pytest

from s2i.errors import ConfigError
from s2i.optimization import OptimizationConfig


@pytest.mark.parametrize("kwargs", [
    dict(delta_theta=180.0), dict(delta_theta=0.5), dict(delta_theta=1e-6),
    dict(action_type="relative"), dict(action_type="absolute"), dict(action_type="auto"),
    dict(pos_scale=1e-6, rot_scale=1e-6), dict(rot_dims=()),
])
def test_valid_options_are_accepted(kwargs):
    OptimizationConfig(**kwargs)


@pytest.mark.parametrize("kwargs,message", [
    (dict(delta_theta=0.0), r"^delta_theta must be in \(0, 180\] degrees, got 0.0$"),
    (dict(delta_theta=-5.0), r"^delta_theta must be in \(0, 180\] degrees, got -5.0$"),
    (dict(delta_theta=180.5), r"^delta_theta must be in \(0, 180\] degrees, got 180.5$"),
    (dict(action_type="joint"), r"^action_type must be auto, relative or absolute, got 'joint'$"),
    (dict(pos_dims=(0, 1)), r"^pos_dims must name 3 action dimensions, got \(0, 1\)$"),
    (dict(pos_dims=(0, 1, 2, 3)), r"^pos_dims must name 3 action dimensions, got \(0, 1, 2, 3\)$"),
    (dict(pos_scale=0.0), r"^pos_scale must be a finite number in \[1e-06, 1000\], got 0.0$"),
    (dict(rot_scale=0.0), r"^rot_scale must be a finite number in \[1e-06, 1000\], got 0.0$"),
    (dict(pos_scale=-1.0), r"^pos_scale must be a finite number in \[1e-06, 1000\], got -1.0$"),
    (dict(pos_scale=1e-320), r"^pos_scale must be a finite number in \[1e-06, 1000\], got 1e-320$"),
    (dict(rot_scale=float("inf")), r"^rot_scale must be a finite number in \[1e-06, 1000\], got inf$"),
    (dict(gripper_hold=-1.0), r"^gripper_hold must be a finite number >= 0, got -1.0$"),
    (dict(relabel_mode="jump"), r"^relabel_mode must be one of target, speed, pace, resequence, none, got 'jump'$"),
])
def test_invalid_options_are_rejected_with_their_reason(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        OptimizationConfig(**kwargs)
