"""The labels loop at the edges: which segments of a run to ask about (:mod:`s2i.review.queries`)
and the local review page where a person answers (:mod:`s2i.review.app`)."""
