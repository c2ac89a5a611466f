"""SelectionConfig: paper defaults, validation with ConfigError, round trip through a dict."""

from __future__ import annotations

import pytest

from s2i.errors import ConfigError
from s2i.selection import SelectionConfig


def test_paper_defaults() -> None:
    c = SelectionConfig()
    assert (c.embedding_dim, c.k, c.delta_c, c.n_positive_per_demo, c.n_negative_per_demo, c.lr) == (256, 64, 0.5, 500, 500, 0.005)
    assert c.image_keys == () and c.state_based and c.pretrained_weights is None


@pytest.mark.parametrize("kw, match", [
    ({"k": 0}, "k must be a positive integer"),
    ({"embedding_dim": 255}, "even"),
    ({"delta_c": 1.5}, "delta_c"),
    ({"backbone": "vit"}, "backbone must be one of"),
    ({"temperature": 0}, "temperature must be > 0"),
    ({"views": ("top", "top")}, "views"),
    ({"noise_kinds": ("teleport",)}, "noise_kinds"),
    ({"max_compose": 4, "noise_kinds": ("loop", "detour")}, "max_compose"),
    ({"camera_calibration": {"cam": {"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "world_to_camera": [[1, 0, 0, 0]] * 4}}}, "not in image_keys"),
    ({"image_keys": ("cam",), "camera_calibration": {"cam": {"K": [[1, 0], [0, 1]]}}}, "3x3"),
    ({"workspace": ((0, 0, 0), (1, 1, -1))}, "workspace"),
    ({"pretrained_weights": "w.pth"}, "resnet18/resnet50"),
    ({"path_frame": "object"}, "path_frame must be one of"),
    ({"context_length": -1}, "context_length must be an integer >= 0"),
    ({"context_length": 2.5}, "context_length must be an integer >= 0"),
    ({"image_size": 16}, "image_size"),
])
def test_bad_options_raise_config_error(kw, match) -> None:
    with pytest.raises(ConfigError, match=match):
        SelectionConfig(**kw)


def test_dict_round_trip_and_differences() -> None:
    k = [[50.0, 0, 24], [0, 50.0, 24], [0, 0, 1]]
    t = [[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 2], [0, 0, 0, 1]]
    c = SelectionConfig(image_keys=("cam",), camera_calibration={"cam": {"K": k, "world_to_camera": t}}, seed=3)
    back = SelectionConfig.from_dict(c.to_dict())
    assert back == c and hash(back) == hash(c)
    assert SelectionConfig(k=8).differences(SelectionConfig(k=16)) == ["k: 8 != 16"]
    with pytest.raises(ConfigError, match="unknown selection options"):
        SelectionConfig.from_dict({**c.to_dict(), "colour": 1})
