"""s2i: Select Segments to Imitate.

Split demonstrations into segments at keyframes (section III-B), judge each segment against a few
expert demos (section III-C), and repair the low-quality ones by trajectory optimization with
action relabeling (section III-D), keeping 100% of the data usable.
"""

from s2i.episode import HIGH, LOW, UNLABELED, Annotation, Episode, KeyMap, Segment
from s2i.errors import S2IError

__version__ = "0.1.0"

__all__ = ["Annotation", "Episode", "KeyMap", "Segment", "HIGH", "LOW", "UNLABELED", "S2IError", "__version__"]
