"""Segment selection (paper, section III-C): a contrastive segment model and a distance-weighted vote.

Public API::

    from s2i.selection import SelectionConfig, SegmentSelector
    sel = SegmentSelector(SelectionConfig()).fit(expert_segments)
    scores = sel.score(segments); labels = sel.predict(segments); z = sel.embed(segments)

:class:`SelectionConfig` needs numpy only (the command line reads its options without torch);
the model and the vote load torch when first named.
"""

from s2i.selection.config import SelectionConfig

_LAZY = {"SegmentSelector": "s2i.selection.selector", "knn_vote": "s2i.selection.vote"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 's2i.selection' has no attribute {name!r}")


__all__ = ["SelectionConfig", "SegmentSelector", "knn_vote"]
