"""Segment selection as an estimator (paper, section III-C).

>>> sel = SegmentSelector(SelectionConfig()).fit(expert_segments)   # doctest: +SKIP
>>> labels = sel.predict(segments)                                  # doctest: +SKIP

``fit`` renders the expert segments, augments them (500 positives + 500 negatives per expert
demo), trains the two-branch encoder with the two-class contrastive loss and embeds the labeled
set (experts + positives + negatives). ``score`` is the distance-weighted kNN vote's weighted
positive share on the trained representation; ``predict`` thresholds it at delta_c.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from collections.abc import Iterable, Sequence, Sized
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from s2i.episode import HIGH, LOW, Episode, Segment
from s2i.errors import ConfigError, DataError
from s2i.io.atomic import atomic_path
from s2i.progress import ticker
from s2i.selection.augment import Sample, augment, positive_view
from s2i.selection.config import SelectionConfig, torch_load_reason
from s2i.selection.labels import NEGATIVE_KINDS
from s2i.selection.model import SegmentEncoder
from s2i.selection.render import RenderFrame, SegmentRenderer
from s2i.selection.smoothness import RoughnessReference, adjust_scores
from s2i.selection.train import train_encoder
from s2i.selection.vote import knn_vote

MODEL_FORMAT = "s2i.selection/1"

_EMBED_BATCH = 256


class Judgement(NamedTuple):
    """What :meth:`SegmentSelector.judge` says of N segments."""

    score: np.ndarray  # (N,) float64 in [0, 1]: the vote, moved by the roughness check
    z: np.ndarray  # (N, D) float32 L2-normalised representations
    roughness: np.ndarray | None  # (N,) float64 r / r*_phase; None for a model without a roughness reference


def _check_segments(segments: Sequence[Segment], config: SelectionConfig, what: str) -> list[Segment]:
    segs = list(segments)
    for s in segs:
        if not isinstance(s, Segment):
            raise DataError(
                f"{what} must be s2i.episode.Segment objects, got {type(s).__name__}; "
                "build them with s2i.segmentation.segments_of(episode, segment_episode(episode))"
            )
        if s.length < 1:
            raise DataError(f"{what}: segment {s.index} of episode {s.episode.name!r} is empty ([{s.start}, {s.stop}))")
        missing = [k for k in config.image_keys if k not in s.episode.images]
        if missing:
            have = sorted(s.episode.images) or "none"
            raise DataError(
                f"{what}: episode {s.episode.name!r} has no image key(s) {missing} (it has: {have}); "
                "load the dataset with those camera keys, or set image_keys=() for state-based selection"
            )
    return segs


def _check_labeled(labeled: Sequence[tuple[Segment, int]], config: SelectionConfig) -> list[tuple[Segment, int]]:
    pairs = list(labeled)
    bad = [q for _, q in pairs if q not in (HIGH, LOW)]
    if bad:
        raise DataError(f"labeled segments need the label HIGH ({HIGH}) or LOW ({LOW}), got {bad[0]!r}")
    _check_segments([s for s, _ in pairs], config, "labeled segments")
    return pairs


def labeled_samples(
    paths: Sequence[np.ndarray],
    qualities: Sequence[int],
    first: int,
    views: int,
    config: SelectionConfig,
    frame: RenderFrame,
    rng: np.random.Generator,
) -> list[Sample]:
    """Training samples of segments a person judged: each segment itself (kind ``user_high`` or
    ``user_low``) and ``views`` viewpoint augmentations of it with its label (kind
    ``user_high_view`` or ``user_low_view``).

    Args:
        paths: (L_i, D) path of each labeled segment.
        qualities: its label, HIGH or LOW.
        first: index of the first labeled segment among all segments rendered (experts first).
        views: augmentations per labeled segment (:func:`views_per_label`).
    """
    out: list[Sample] = []
    for i, (p, q) in enumerate(zip(paths, qualities)):
        high = q == HIGH
        out.append(
            Sample(np.asarray(p, dtype=np.float64), first + i, first + i, high, "user_high" if high else "user_low")
        )
        kind = "user_high_view" if high else "user_low_view"
        out += [Sample(positive_view(p, rng, config, frame), first + i, first + i, high, kind) for _ in range(views)]
    return out


def views_per_label(n_labeled: int, n_expert_samples: int, config: SelectionConfig) -> int:
    """``config.label_views``, or fewer when the labels' views would outnumber the experts'
    augmentations: all labels' views together stay within ``n_expert_samples``, split evenly,
    so that training on labels costs at most one more fit on the experts however many there are.
    """
    if n_labeled == 0:
        return 0
    return min(config.label_views, n_expert_samples // n_labeled)


def segment_path(segment: Segment) -> np.ndarray:
    """(L, 4) float64 path of a segment: end-effector position, then the gripper opening.

    The opening is the spread of the gripper joints (first minus last, as the segmentation
    does), or the gripper command (last action dimension) when the episode has no gripper
    state.
    """
    ep = segment.episode
    pos = np.asarray(segment.eef_pos, dtype=np.float64)
    if ep.gripper is not None and np.asarray(ep.gripper).ndim == 2:
        g = np.asarray(ep.gripper[segment.start : segment.stop], dtype=np.float64)
        opening = g[:, 0] - g[:, -1] if g.shape[1] > 1 else g[:, 0]
    else:
        opening = np.asarray(segment.actions[:, -1], dtype=np.float64)
    return np.concatenate([pos, opening[:, None]], axis=1)


def context_window(segment: Segment, length: int) -> Segment:
    """What a segment is judged on: itself, or for a segment shorter than ``length`` steps the
    window of ``length`` steps ending where it ends (starting where it starts when it opens its
    demo), clipped to the episode. Keeps ``index``.
    """
    if length <= 0 or segment.length >= length:
        return segment
    total = segment.episode.length
    start = 0 if segment.start == 0 else max(0, segment.stop - length)
    return Segment(segment.episode, start, min(total, start + length), segment.index)


def round_two_checkpoint(checkpoint: str | Path) -> Path:
    """Training checkpoint of self-training's second fit, beside the first's (a.pt -> a.round2.pt)."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(f"{checkpoint.stem}.round2{checkpoint.suffix}")


def _end_image(renderer: SegmentRenderer, end_frames: list[np.ndarray]) -> np.ndarray:
    """``renderer.render_end(end_frames)`` for data with image keys (never state-based, so never None)."""
    end = renderer.render_end(end_frames)
    if end is None:
        raise ConfigError("the segment renderer is state-based but image keys were given")  # a programming error
    return end


def _window_copy(segment: Segment) -> Segment:
    """``segment`` on a copy of just its steps, so that a kept segment does not hold its whole
    demo (and the demo's camera frames) in memory."""
    ep, w = segment.episode, slice(segment.start, segment.stop)
    part = Episode(
        name=ep.name,
        actions=ep.actions[w].copy(),
        eef_pos=ep.eef_pos[w].copy(),
        eef_quat=None if ep.eef_quat is None else ep.eef_quat[w].copy(),
        gripper=None if ep.gripper is None else ep.gripper[w].copy(),
        images={k: v[w].copy() for k, v in ep.images.items()},
    )
    return Segment(part, 0, segment.length, segment.index)


def _fingerprint(segments: Sequence[Segment]) -> str:
    """Hash of the expert paths (and their episodes' names): identifies a training set."""
    h = hashlib.sha256()
    for s in segments:
        h.update(f"{s.episode.name}:{s.start}:{s.stop};".encode())
        h.update(np.ascontiguousarray(s.eef_pos, dtype=np.float64).tobytes())
    return h.hexdigest()


class SegmentSelector:
    """Select segments to imitate: a contrastive segment model plus a distance-weighted vote.

    Hyperparameters live in ``config``; fitted state ends in ``_``:

    Attributes:
        frame_: ``RenderFrame`` fitted on the experts (virtual camera box, reference speeds).
        model_: the trained ``SegmentEncoder`` (eval mode).
        labeled_embeddings_: (M, D) float32 representations of experts, positives, negatives.
        labeled_kinds_: (M,) str, ``"expert"`` | ``"positive"`` | ``"negative"``, and for a
            person's labels ``"user_high"`` | ``"user_low"`` and their ``"_view"`` kinds.
        roughness_: ``RoughnessReference`` of the expert segments (used when
            ``config.smoothness_weight`` > 0).
        references_: number of unlabeled segments that joined D*_s by self-training (0 when
            ``config.self_training`` is None).
        train_losses_: mean loss per epoch (of the second fit, with self-training).
        timings_: seconds per stage (render, augment, train, embed_labeled; embed, vote after
            the latest ``score``).
    """

    labeled_embeddings_: np.ndarray
    labeled_kinds_: np.ndarray

    def __init__(self, config: SelectionConfig | None = None) -> None:
        self.config = config if config is not None else SelectionConfig()
        self.timings_: dict[str, float] = {}

    # -- fitting -----------------------------------------------------------------------------

    def fit(
        self,
        expert_segments: Sequence[Segment],
        checkpoint: str | Path | None = None,
        progress: bool = False,
        unlabeled: Iterable[Sequence[Segment]] | None = None,
        labeled: Sequence[tuple[Segment, int]] = (),
    ) -> SegmentSelector:
        """Train on the expert segments D*_s (section III-C).

        Args:
            expert_segments: segments of the expert demos (grouped into demos by episode).
            checkpoint: training checkpoint file, written every epoch and resumed from if present
                (self-training's second fit uses :func:`round_two_checkpoint` of it).
            progress: show a progress bar while training.
            unlabeled: with ``config.self_training``: the segments of the data to be judged, one
                demo's segments at a time (streamed; only the chosen ones are kept), see
                :meth:`_self_train`. Needed then, ignored otherwise.
            labeled: segments a person judged, with their label (HIGH or LOW;
                :mod:`s2i.selection.labels`). Each joins the labeled set with its label, a high one
                as a reference beside the experts', a low one as a real negative, together with
                :func:`views_per_label` views of it (the positives' viewpoint augmentation, which
                keeps a path's quality) under the same label, in training and in the vote.

        Returns:
            self.
        """
        cfg = self.config
        segs = [context_window(s, cfg.context_length) for s in _check_segments(expert_segments, cfg, "expert segments")]
        if not segs:
            raise DataError(
                "no expert segments: segment selection needs at least one expert demo with one segment "
                "(check the expert filter key / demo list you passed)"
            )
        t0 = time.perf_counter()
        paths = [segment_path(s) for s in segs]
        self.frame_ = RenderFrame.fit(paths, cfg)
        renderer = SegmentRenderer(cfg, self.frame_)
        # Demo identity: the episode object (names may repeat across datasets).
        demo_ids: dict[int, int] = {}
        demo_of = np.array([demo_ids.setdefault(id(s.episode), len(demo_ids)) for s in segs])
        samples = augment(paths, demo_of, cfg, self.frame_, np.random.default_rng(cfg.seed))
        user = [_window_copy(context_window(s, cfg.context_length)) for s, _ in _check_labeled(labeled, cfg)]
        # Their own generator: the experts' augmentations are those of a fit without labels.
        user_samples = labeled_samples(
            [segment_path(s) for s in user],
            [q for _, q in labeled],
            len(segs),
            views_per_label(len(user), len(samples), cfg),
            cfg,
            self.frame_,
            np.random.default_rng([cfg.seed, 1]),
        )
        t1 = time.perf_counter()
        stages = self._learn(samples + user_samples, segs + user, renderer, checkpoint=checkpoint, progress=progress)
        self.roughness_: RoughnessReference | None = RoughnessReference.fit(segs)
        self.timings_ = {"augment_s": t1 - t0, **stages}
        self.references_ = 0
        if cfg.self_training is not None:
            if unlabeled is None:
                raise ConfigError(
                    "self_training is set, so fit needs the segments to be judged: "
                    "fit(expert_segments, unlabeled=<one list of segments per demo>)"
                )
            self._self_train(
                segs, demo_of, unlabeled, None if checkpoint is None else round_two_checkpoint(checkpoint), progress
            )
        return self

    def _self_train(
        self,
        segs: list[Segment],
        demo_of: np.ndarray,
        unlabeled: Iterable[Sequence[Segment]],
        checkpoint: Path | None,
        progress: bool,
    ) -> None:
        """Self-training (ours, not in the paper): refit with the confident unlabeled segments as references.

        The model just fitted on the experts scores every unlabeled segment; those scored >=
        ``config.self_training`` join D*_s, and a fresh model (same seed) is fitted on both. The
        chosen segments' demos are dealt round-robin, in the order they come, into as many
        pseudo demos as there are expert demos, so that their augmentation budget (500 + 500 per
        demo) equals the experts'. The render frame and the roughness reference stay the
        experts'. Without any chosen segment the first model stays. Sets ``references_``.
        """
        cfg = self.config
        t0 = time.perf_counter()
        n_demos = int(demo_of.max()) + 1
        refs: list[Segment] = []
        ref_demo: list[int] = []
        donors = 0  # unlabeled demos that gave at least one reference
        total = len(unlabeled) if isinstance(unlabeled, Sized) else None
        with ticker(total, "self-training: score the unlabeled demos", progress) as advance:
            for demo in unlabeled:
                demo = _check_segments(demo, cfg, "unlabeled segments")
                chosen: np.ndarray | list[int] = np.flatnonzero(self.score(demo) >= cfg.self_training) if demo else []
                if len(chosen):
                    ref_demo += [n_demos + donors % n_demos] * len(chosen)
                    refs += [_window_copy(context_window(demo[i], cfg.context_length)) for i in chosen]
                    donors += 1
                advance()
        self.references_ = len(refs)
        self.timings_["self_training_score_s"] = time.perf_counter() - t0
        if not refs:
            return
        t0 = time.perf_counter()
        both = segs + refs
        samples = augment(
            [segment_path(s) for s in both],
            np.concatenate([demo_of, ref_demo]),
            cfg,
            self.frame_,
            np.random.default_rng(cfg.seed),
        )
        self.timings_["round2_augment_s"] = time.perf_counter() - t0
        stages = self._learn(samples, both, SegmentRenderer(cfg, self.frame_), checkpoint=checkpoint, progress=progress)
        self.timings_.update({f"round2_{k}": v for k, v in stages.items()})

    def _learn(
        self,
        samples: list[Sample],
        segs: list[Segment],
        renderer: SegmentRenderer,
        checkpoint: str | Path | None = None,
        progress: bool = False,
    ) -> dict[str, float]:
        """Render the labeled samples, train a fresh encoder on them and embed them.

        Sets ``model_``, ``train_losses_``, ``labeled_embeddings_`` and ``labeled_kinds_``;
        returns the seconds of each stage (render, train, embed_labeled).
        """
        cfg = self.config
        t0 = time.perf_counter()
        start, end = self._render_samples(samples, segs, renderer)
        t1 = time.perf_counter()
        positive = torch.tensor([s.positive for s in samples])
        with torch.random.fork_rng(devices=[]):
            # Initialisation from the config's seed without touching the caller's global RNG.
            torch.manual_seed(cfg.seed)
            self.model_ = SegmentEncoder(cfg, renderer.start_channels, renderer.end_channels)
        threads = torch.get_num_threads()
        torch.set_num_threads(cfg.train_threads)
        try:
            self.train_losses_ = train_encoder(
                self.model_,
                start,
                end,
                positive,
                cfg,
                checkpoint=checkpoint,
                fingerprint=_fingerprint(segs),
                progress=progress,
            )
        finally:
            torch.set_num_threads(threads)
        t2 = time.perf_counter()
        self.labeled_embeddings_ = self._embed_tensors(start, end)
        self.labeled_kinds_ = np.array([s.kind for s in samples])
        return {"render_s": t1 - t0, "train_s": t2 - t1, "embed_labeled_s": time.perf_counter() - t2}

    def _render_samples(
        self, samples: list[Sample], segs: list[Segment], renderer: SegmentRenderer
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        keys = self.config.image_keys
        starts = [[s.image(k, 0) for k in keys] for s in segs] if keys else [None] * len(segs)
        ends = [_end_image(renderer, [s.image(k, -1) for k in keys]) for s in segs] if keys else None
        start = torch.from_numpy(np.stack([renderer.render_start(x.points, starts[x.source]) for x in samples]))
        end = None if ends is None else torch.from_numpy(np.stack([ends[x.end_source] for x in samples]))
        return start, end

    # -- inference ---------------------------------------------------------------------------

    def _check_fitted(self) -> None:
        if not hasattr(self, "model_"):
            raise ConfigError(
                "this SegmentSelector is not fitted: call fit(expert_segments) or SegmentSelector.load(path)"
            )

    @torch.no_grad()
    def _embed_tensors(self, start: torch.Tensor, end: torch.Tensor | None) -> np.ndarray:
        self.model_.eval()
        out = [
            self.model_(start[i : i + _EMBED_BATCH], None if end is None else end[i : i + _EMBED_BATCH])
            for i in range(0, start.shape[0], _EMBED_BATCH)
        ]
        if not out:
            return np.zeros((0, self.config.embedding_dim), dtype=np.float32)
        return torch.cat(out).numpy().astype(np.float32)

    def render(self, segments: Sequence[Segment]) -> tuple[np.ndarray, np.ndarray | None]:
        """Branch inputs of segments: start (N, Cs, S, S) uint8, end (N, Ce, S, S) uint8 or None."""
        self._check_fitted()
        segs = [
            context_window(s, self.config.context_length) for s in _check_segments(segments, self.config, "segments")
        ]
        renderer = SegmentRenderer(self.config, self.frame_)
        keys = self.config.image_keys
        cs, size = renderer.start_channels, self.config.image_size
        start = (
            np.stack(
                [renderer.render_start(segment_path(s), [s.image(k, 0) for k in keys] if keys else None) for s in segs]
            )
            if segs
            else np.zeros((0, cs, size, size), np.uint8)
        )
        end = None
        if keys:
            end = (
                np.stack([_end_image(renderer, [s.image(k, -1) for k in keys]) for s in segs])
                if segs
                else np.zeros((0, renderer.end_channels, size, size), np.uint8)
            )
        return start, end

    def embed(self, segments: Sequence[Segment]) -> np.ndarray:
        """(N, D) float32 L2-normalised representations z of ``segments``."""
        t0 = time.perf_counter()
        start, end = self.render(segments)
        z = self._embed_tensors(torch.from_numpy(start), None if end is None else torch.from_numpy(end))
        self.timings_["embed_s"] = time.perf_counter() - t0
        return z

    def judge(self, segments: Sequence[Segment]) -> Judgement:
        """The selector's judgement of ``segments``: vote scores, representations and roughness.

        A score is the weighted positive share of the segment's distance-weighted k-NN vote
        among the labeled set (section III-C), moved by the roughness check when
        ``config.smoothness_weight`` > 0 (``smoothness.py``).
        """
        z = self.embed(segments)
        t0 = time.perf_counter()
        positive = ~np.isin(self.labeled_kinds_, NEGATIVE_KINDS)
        s = knn_vote(z, self.labeled_embeddings_, positive, k=self.config.k)
        ratio = None
        if self.roughness_ is not None:
            ratio = self.roughness_.ratio([context_window(x, self.config.context_length) for x in segments])
        w = self.config.smoothness_weight
        if w > 0:
            if ratio is None:
                raise ConfigError(
                    "this selection model has no roughness reference (it was saved before the roughness "
                    "check), so smoothness_weight must be 0 for it; refit the model to use the check"
                )
            s = adjust_scores(s, ratio, w)
        self.timings_["vote_s"] = time.perf_counter() - t0
        return Judgement(s, z, ratio)

    def score(self, segments: Sequence[Segment]) -> np.ndarray:
        """(N,) float64 scores in [0, 1] of ``segments`` (see :meth:`judge`)."""
        return self.judge(segments).score

    def labels(self, scores: np.ndarray) -> np.ndarray:
        """(N,) int8 labels of (N,) vote scores: ``HIGH`` (1) iff score >= delta_c, else ``LOW`` (0)."""
        return np.where(np.asarray(scores) >= self.config.delta_c, HIGH, LOW).astype(np.int8)

    def predict(self, segments: Sequence[Segment]) -> np.ndarray:
        """(N,) int8 labels of ``segments`` (see :meth:`labels`)."""
        return self.labels(self.score(segments))

    # -- persistence -------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """Write config, frame, weights and labeled embeddings to one file (atomically)."""
        self._check_fitted()
        path = Path(path)
        if self.roughness_ is None:
            raise ConfigError(
                "this selection model was loaded from a file written before the roughness check and has "
                "no roughness reference to save; refit it to save it"
            )
        renderer = SegmentRenderer(self.config, self.frame_)
        state = {
            "format": MODEL_FORMAT,
            "config": self.config.to_dict(),
            "frame": self.frame_.to_dict(),
            "channels": [renderer.start_channels, renderer.end_channels],
            "model": self.model_.state_dict(),
            "labeled_embeddings": torch.from_numpy(np.ascontiguousarray(self.labeled_embeddings_)),
            "labeled_kinds": [str(k) for k in self.labeled_kinds_],
            "train_losses": [float(x) for x in self.train_losses_],
            "roughness": self.roughness_.to_dict(),
            "references": int(getattr(self, "references_", 0)),
        }
        with atomic_path(path) as tmp:
            torch.save(state, tmp)
        return path

    @classmethod
    def load(cls, path: str | Path, config: SelectionConfig | None = None) -> SegmentSelector:
        """Read a file written by :meth:`save`.

        Args:
            config: if given, the stored configuration must equal it (else ``ConfigError`` lists
                the differences).
        """
        path = Path(path)
        if path.is_dir():
            raise DataError(
                f"selection model {path} is a folder; give the model file's path (e.g. {path / 'model.pt'})"
            )
        if not path.is_file():
            raise DataError(f"selection model {path} does not exist")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises several types for foreign files
            raise ConfigError(
                f"{path} is not an s2i selection model (torch cannot load it: {torch_load_reason(exc)}); give a model.pt "
                "written by s2i run, or a path that does not exist yet to train and save one there"
            ) from None
        if not isinstance(state, dict) or state.get("format") != MODEL_FORMAT:
            raise ConfigError(f"{path} is not an s2i selection model (expected format {MODEL_FORMAT!r})")
        # Files written before the roughness check have neither the reference nor the option: the vote alone.
        stored = SelectionConfig.from_dict({**SelectionConfig.BEFORE_ADDED, **state["config"]})
        if config is not None and config != stored:
            raise ConfigError(
                f"selection model {path} was trained with another configuration: "
                f"{'; '.join(config.differences(stored))}"
            )
        sel = cls(stored)
        sel.frame_ = RenderFrame.from_dict(state["frame"])
        sc, ec = state["channels"]
        # The weights file is not needed to rebuild: the stored state dict replaces it.
        sel.model_ = SegmentEncoder(dataclasses.replace(stored, pretrained_weights=None), int(sc), int(ec))
        sel.model_.load_state_dict(state["model"])
        sel.model_.eval()
        sel.labeled_embeddings_ = state["labeled_embeddings"].numpy().astype(np.float32)
        sel.labeled_kinds_ = np.array(state["labeled_kinds"])
        sel.train_losses_ = list(state["train_losses"])
        sel.roughness_ = RoughnessReference.from_dict(state["roughness"]) if "roughness" in state else None
        sel.references_ = int(state.get("references", 0))
        return sel
