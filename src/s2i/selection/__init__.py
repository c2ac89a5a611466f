"""Segment selection (paper, section III-C): a contrastive segment model and a distance-weighted vote.

Public API::

    from s2i.selection import SelectionConfig, SegmentSelector
    sel = SegmentSelector(SelectionConfig()).fit(expert_segments)
    scores = sel.score(segments); labels = sel.predict(segments); z = sel.embed(segments)
"""

from s2i.selection.config import SelectionConfig
from s2i.selection.selector import SegmentSelector
from s2i.selection.vote import knn_vote

__all__ = ["SelectionConfig", "SegmentSelector", "knn_vote"]
