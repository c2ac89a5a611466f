"""Dataset formats behind one registry: detect by path, read episodes, write annotated copies.

Importing this package registers every built-in format.
"""

from s2i.formats import (
    lerobot_write,  # noqa: F401,E402  (registers the LeRobot format)
    npz,  # noqa: F401,E402  (registers the format)
    replay_buffer,  # noqa: F401,E402  (registers the format)
    robomimic,  # noqa: F401  (registers the format)
)
from s2i.formats.base import (
    BOUNDARIES,
    KEPT,
    MASK_HIGH,
    MASK_LOW,
    ORIGINAL_ACTIONS,
    QUALITY,
    SCORE,
    SEGMENT_INDEX,
    WEIGHT,
    DatasetFormat,
    DatasetReader,
    formats,
    get_format,
    open_dataset,
    register,
)

__all__ = [
    "BOUNDARIES",
    "KEPT",
    "MASK_HIGH",
    "MASK_LOW",
    "ORIGINAL_ACTIONS",
    "QUALITY",
    "SCORE",
    "SEGMENT_INDEX",
    "WEIGHT",
    "DatasetFormat",
    "DatasetReader",
    "formats",
    "get_format",
    "open_dataset",
    "register",
]
