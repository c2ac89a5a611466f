"""Options of segment selection (paper, section III-C), validated on construction.

The paper fixes the representation size (256), the vote (k = 64, delta_c = 0.5), the augmentation
budget (500 positives + 500 negatives per expert demo), the optimizer (SGD, lr 0.005) and the
backbone (ResNet-50 per branch). Everything else -- rendering, noise magnitudes, epochs -- is ours,
documented per field. The CPU default backbone is the small CNN: ResNet-50's training steps cost
far more on a CPU (docs/log/selection.md, "2026-12-13, Segment selection").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from s2i.errors import ConfigError
from s2i.removed import without_removed

BACKBONES = ("small", "resnet18", "resnet50")
VIEWS = ("top", "front", "side")
NOISE_KINDS = (
    "point_noise",
    "jitter_burst",
    "loop",
    "detour",
    "hesitation",
    "overshoot",
    "wobble",
    "uneven_speed",
    "gripper_flicker",
    "truncate",
)
COLOR_MODES = ("feature", "gradient", "solid")
PACES = ("expert", "own")
PATH_FRAMES = ("world", "chord")

RGB = tuple[float, float, float]


def _as_matrix(value: Any, shape: tuple[int, int], what: str) -> tuple[tuple[float, ...], ...]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ConfigError(f"{what} must be a {shape[0]}x{shape[1]} matrix, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ConfigError(f"{what} contains NaN or inf")
    return tuple(tuple(float(x) for x in row) for row in arr)


def _normalize_calibration(value: Any) -> tuple[tuple[str, tuple, tuple], ...]:
    """Turn ``{key: {"K": 3x3, "world_to_camera" | "camera_pose": 4x4}}`` into hashable tuples.

    The stored form is ``((key, K, world_to_camera), ...)`` sorted by key; a camera pose
    (camera-to-world) is inverted here so the rest of the code sees one convention.
    """
    if value is None:
        return ()
    items = (
        value.items() if isinstance(value, Mapping) else [(v[0], {"K": v[1], "world_to_camera": v[2]}) for v in value]
    )
    out = []
    for key, spec in items:
        if not isinstance(spec, Mapping) or "K" not in spec:
            raise ConfigError(
                f"camera_calibration[{key!r}] must be a mapping with 'K' and 'world_to_camera' or 'camera_pose'"
            )
        k = _as_matrix(spec["K"], (3, 3), f"camera_calibration[{key!r}]['K']")
        if "world_to_camera" in spec:
            t = _as_matrix(spec["world_to_camera"], (4, 4), f"camera_calibration[{key!r}]['world_to_camera']")
        elif "camera_pose" in spec:
            pose = np.asarray(_as_matrix(spec["camera_pose"], (4, 4), f"camera_calibration[{key!r}]['camera_pose']"))
            t = _as_matrix(np.linalg.inv(pose), (4, 4), "inverted camera_pose")
        else:
            raise ConfigError(
                f"camera_calibration[{key!r}] needs 'world_to_camera' (4x4) or 'camera_pose' (4x4, camera-to-world)"
            )
        out.append((str(key), k, t))
    return tuple(sorted(out))


def _tuplify(value: Any) -> Any:
    """Lists (e.g. from a saved dict) back to tuples so configs compare equal after a round trip."""
    if isinstance(value, (list, tuple)):
        return tuple(_tuplify(v) for v in value)
    return value


def torch_load_reason(exc: BaseException, limit: int = 160) -> str:
    """The gist of ``exc`` on one short line. torch's refusal of a file that holds more than
    tensors runs to many lines of advice about ``weights_only``; of it, only the unpickler's reason
    is kept (s2i loads model files with ``weights_only=True`` only: unpickling can run code)."""
    raw = str(exc).replace("\x1b[1m", "").replace("\x1b[0m", "")
    marker = "WeightsUnpickler error:"
    if marker in raw:
        text = raw.split(marker, 1)[1].strip().splitlines()[0].split(". ")[0].strip()
    else:
        text = f"{type(exc).__name__}: {' '.join(raw.split())}" if raw.strip() else type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3].rstrip() + "..."


@dataclass(frozen=True)
class SelectionConfig:
    """Options of the segment model, its augmentations and the vote.

    Attributes (paper values marked [paper]):
        embedding_dim: size of the representation z, half from each branch [paper: 256].
        k: neighbours in the distance-weighted vote [paper: 64].
        delta_c: a segment is high quality iff its weighted positive share >= delta_c [paper: 0.5].
        n_positive_per_demo / n_negative_per_demo: augmented samples per expert demo [paper: 500
            each]; a demo's budget is split evenly over its segments (remainder to the first ones).
        lr: SGD learning rate [paper: 0.005]. momentum, weight_decay: SGD's other knobs (ours;
            plain SGD by default, as the paper says). With the paper's loss normalisation the
            gradient is ~B times SupCon's, so lr 0.005 here is like SupCon's lr ~0.3.
        temperature: t of the contrastive loss (ours: 0.1, SupCon's usual value).
        loss_reduction: ``"paper"`` is the equation of section III-C as printed (each class's sum
            over anchor-positive pairs divided by the class size); ``"supcon"`` divides each
            anchor's sum by its number of positives as in Khosla et al.
        epochs, batch_size: training length (CPU default sized for a < 3 min fit on 2 cores).
        backbone: ``"small"`` (4-stage CNN, CPU default), ``"resnet18"``, ``"resnet50"`` [paper].
        pretrained_weights: local path of a torchvision state dict for the ResNet backbone, loaded
            into both branches; None trains from scratch. Nothing is ever downloaded.
        image_size: side in pixels of every branch input (square).
        line_width: path thickness in pixels.
        color_mode: how the path is coloured. ``"feature"`` (default): R = time along the segment
            (per point), G = dwell (log of the number of steps spent on the pixel, saturating at
            16), B = acceleration (second difference / twice the experts' 95th percentile), each
            mapped to [0, 0.8] so the path never fades into a white background -- this is what
            makes hesitation (bright G) and sub-pixel jitter (saturated B) visible.
            ``"gradient"``: path_colors[0] at the start to path_colors[1] at the end.
            ``"solid"``: path_colors[0] (the official release's red line).
        path_colors: two RGB colours in [0, 1] for the gradient / solid modes.
        pace: what the speed-dependent parts of the rendering (the feature colours' dwell and
            acceleration, the profile view's speed curve and time axis) are relative to.
            ``"expert"`` (default): the experts' reference step, so a uniformly slower clean
            segment looks unlike the experts'. ``"own"`` (ours): the segment's own pace (90th
            percentile of its steps), so that a segment replayed uniformly faster or slower renders
            alike, while a pause or jitter, local changes of pace, still shows. Operators differ
            in their pace without making mistakes.
        views: virtual views drawn for state-based data (``image_keys`` empty), stacked as channels
            of the start branch input: ``"top"`` looks down -z, ``"front"`` looks along -x, ``"side"``
            along -y. Two orthogonal views keep the 3D shape of the path.
        virtual_camera: ``"orthographic"`` (default: the path's metric scale is the same anywhere in
            the workspace) or ``"pinhole"`` for the virtual views.
        profile_view: add three channels to the start input with the segment's speed, distance
            to its end point and gripper opening drawn over time (ours, see
            ``render.profile_view``): the virtual views show where the hand went, this shows how
            (hesitation, jitter, corrections, grasps) at any pace.
        path_frame: where a state-based path is drawn in the virtual views (image data: unchanged,
            the path goes through the calibrated camera). ``"world"``: at its
            recorded position. ``"chord"`` (ours): moved so that its start-end chord's midpoint
            sits at the box's centre, turned about the vertical axis so that the chord heads along
            +x. The paper's positives are the path "from other perspectives"; this makes the
            drawing the same from every start state and heading, so an approach from a start
            state no expert used looks like the experts' approaches, while shape, tilt, speed and
            gripper (what quality is about) stay.
        context_length: a segment shorter than this many steps is judged on the window of this
            many steps that ends where it ends (begins where it begins, for a demo's first
            segment), in training and in the vote alike; 0 judges every segment alone (ours:
            keyframe merging leaves only a demo's last piece shorter than ``min_gap`` = 15 steps,
            e.g. an 8-step retreat after release, nearly static, which alone says little about
            quality; the official release merges keyframes closer than 15 steps).
        workspace: fixed world box ((xmin, ymin, zmin), (xmax, ymax, zmax)) the virtual cameras
            frame; None = the expert paths' bounding box grown by ``workspace_margin`` on each side.
            It is fitted once and never per segment, so absolute position and scale survive.
        workspace_margin: fraction of the box's largest half-extent added on every side.
        image_keys: camera observation keys used as start/end images; empty = state-based (white
            images, as the paper does for state-based tasks).
        camera_calibration: per image key ``{"K": 3x3, "world_to_camera": 4x4}`` or
            ``{"K": 3x3, "camera_pose": 4x4}`` (camera-to-world, OpenCV axes: x right, y down, z
            forward); K is for the dataset's image resolution. Keys without calibration get the
            virtual views drawn over their start image (not aligned with the scene).
        chord_rotation_deg, view_rotation_deg, view_scale, view_shift: positive augmentations. A
            positive is the path rotated about its start-end chord by up to chord_rotation_deg,
            seen from a camera turned by up to view_rotation_deg about the path's start, moved
            nearer/farther (scale within 1 -+ view_scale) and shifted by up to view_shift x the
            workspace half-extent. Wide enough that other good segments of the same task
            (objects elsewhere, another pace) fall among the positives.
        time_scale: positives are also replayed uniformly faster or slower by up to this fraction
            (ours: a calm expert at another pace is still an expert; hesitation is local).
        noise_kinds: trajectory noises for negatives; each negative draws 1..max_compose distinct
            kinds and applies them in sequence, each to the output of the previous one.
        noise_scale: multiplies every noise magnitude (they are expressed in the expert's own
            reference step length and path length, see ``augment.py``).
        mismatch_fraction: share of negatives made by pairing a segment's start image with
            another expert segment's end image (image data only: for state-based data both end
            images are white, such a pair would equal a positive).
        smoothness_weight: lambda of the roughness check beside the vote (``smoothness.py``;
            ours, not in the paper): each score becomes clip(s - lambda (r / r*_phase - 1), 0, 1),
            r the segment path's roughness and r*_phase the roughest expert segment of its
            gripper phase. 0 = the paper's vote alone. Default 1: chosen on family A, then
            tested on the held-out families (docs/results.md, "Selection accuracy on the
            simulated operator families").
        self_training: tau of self-training (ours, not in the paper; ``SegmentSelector.fit``'s
            ``unlabeled``): None = off (default). When set, the model fitted on the experts scores
            the unlabeled (mixed) segments, those scored >= tau join D*_s as extra references, and
            a second model is fitted on both. It helped with one expert demo, not with three;
            tau 0.8 was chosen on the tuning family (docs/results.md, "Self-training with one
            expert demo").
        label_views: viewpoint augmentations (those of the positives, which keep a path's
            quality) of each segment a person labeled, added to the labeled set with its label
            beside the segment itself (ours; ``SegmentSelector.fit``'s ``labeled``). Fewer when
            the labels' views together would outnumber the experts' augmentations
            (``selector.views_per_label``). The default was chosen on the tuning family
            (docs/results.md, "Selection with a few labels from the user").
        seed: seeds augmentation, initialisation and batch order.
        train_threads: torch threads while the encoder trains (the caller's count is restored
            after). Fixed, not the machine's core count: CPU kernels split the batch sums of the
            gradients by thread, so another count gives another model (and other labels) from
            the same seed. Embedding and voting do not depend on it.
    """

    embedding_dim: int = 256
    k: int = 64
    delta_c: float = 0.5
    n_positive_per_demo: int = 500
    n_negative_per_demo: int = 500
    lr: float = 0.005
    momentum: float = 0.0
    weight_decay: float = 1e-4
    temperature: float = 0.1
    loss_reduction: str = "paper"
    epochs: int = 4
    batch_size: int = 64
    backbone: str = "small"
    pretrained_weights: str | None = None
    image_size: int = 64
    line_width: float = 2.0
    color_mode: str = "feature"
    pace: str = "expert"
    path_colors: tuple[RGB, RGB] = ((0.85, 0.1, 0.1), (0.1, 0.1, 0.85))
    views: tuple[str, ...] = ("top", "front")
    virtual_camera: str = "orthographic"
    profile_view: bool = True
    path_frame: str = "world"
    context_length: int = 0
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    workspace_margin: float = 0.25
    image_keys: tuple[str, ...] = ()
    camera_calibration: Any = field(default=())
    chord_rotation_deg: float = 20.0
    view_rotation_deg: float = 20.0
    view_scale: float = 0.15
    view_shift: float = 0.3
    time_scale: float = 0.3
    noise_kinds: tuple[str, ...] = NOISE_KINDS
    max_compose: int = 3
    noise_scale: float = 1.0
    mismatch_fraction: float = 0.25
    smoothness_weight: float = 1.0
    self_training: float | None = None
    label_views: int = 300
    seed: int = 0
    train_threads: int = 2

    # Options whose default is not what s2i did before the option existed, with the value that
    # did: a record written before then (a model file, an annotated dataset) lacks the key and
    # was made with this value, not with today's default.
    BEFORE_ADDED: ClassVar[Mapping[str, Any]] = {"smoothness_weight": 0.0, "label_views": 100}
    # Options earlier versions had (variants whose measured effect was nil or negative), with
    # the value that gives today's behaviour: a record holding one at that value reads as
    # today's configuration; at any other value it describes a model this version cannot make.
    REMOVED: ClassVar[Mapping[str, Any]] = {
        "pace_warp": 0.0,
        "positive_crop": 1.0,
        "style_bow": 0.0,
        "style_profile": 0.0,
        "start_shift": 0.0,
        "label_training": True,  # False put the labels in the vote alone
    }

    def __post_init__(self) -> None:
        # Normalise containers first (a dict calibration, lists from a saved file) so that equal
        # options compare equal and the dataclass stays hashable.
        set_ = lambda name, v: object.__setattr__(self, name, v)  # noqa: E731
        for name in ("path_colors", "views", "workspace", "image_keys", "noise_kinds"):
            set_(name, _tuplify(getattr(self, name)))
        set_("camera_calibration", _normalize_calibration(self.camera_calibration))
        self._validate()

    def _validate(self) -> None:
        def positive_int(name: str) -> None:
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"{name} must be a positive integer, got {v!r}")

        for name in ("embedding_dim", "k", "epochs", "batch_size", "image_size", "max_compose", "train_threads"):
            positive_int(name)
        if (
            not isinstance(self.label_views, (int, np.integer))
            or isinstance(self.label_views, bool)
            or self.label_views < 0
        ):
            raise ConfigError(f"label_views must be an integer >= 0, got {self.label_views!r}")
        # Both classes are needed: without positives (or negatives) the kNN vote can only say one label.
        for name in ("n_positive_per_demo", "n_negative_per_demo"):
            positive_int(name)
        if not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool) or not 0 <= self.seed < 2**63:
            raise ConfigError(f"seed must be an integer from 0 to 2**63 - 1, got {self.seed!r}; give e.g. --seed 0")
        if self.embedding_dim % 2:
            raise ConfigError(f"embedding_dim must be even (half per branch), got {self.embedding_dim}")
        if self.batch_size < 2:
            raise ConfigError("batch_size must be >= 2: the contrastive loss needs pairs")
        for name in (
            "delta_c",
            "lr",
            "temperature",
            "line_width",
            "noise_scale",
            "momentum",
            "weight_decay",
            "smoothness_weight",
        ):
            if not np.isfinite(getattr(self, name)):
                raise ConfigError(f"{name} must be a finite number, got {getattr(self, name)}")
        if not 0.0 <= self.delta_c <= 1.0:
            raise ConfigError(f"delta_c must lie in [0, 1], got {self.delta_c}")
        for name in ("lr", "temperature", "line_width", "noise_scale"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in (
            "momentum",
            "weight_decay",
            "workspace_margin",
            "chord_rotation_deg",
            "view_rotation_deg",
            "view_shift",
            "time_scale",
            "view_scale",
            "smoothness_weight",
        ):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.self_training is not None and not (
            isinstance(self.self_training, (int, float, np.floating))
            and not isinstance(self.self_training, bool)
            and 0.0 < self.self_training <= 1.0
        ):
            raise ConfigError(
                f"self_training must be None (off) or a score threshold in (0, 1], got {self.self_training!r}"
            )
        for name in ("time_scale", "view_scale"):
            if getattr(self, name) >= 0.9:
                raise ConfigError(f"{name} must be < 0.9, got {getattr(self, name)}")
        if not 0.0 <= self.mismatch_fraction <= 1.0:
            raise ConfigError(f"mismatch_fraction must lie in [0, 1], got {self.mismatch_fraction}")
        if self.image_size < 32:
            raise ConfigError(f"image_size must be >= 32 pixels, got {self.image_size}")
        if self.backbone not in BACKBONES:
            raise ConfigError(f"backbone must be one of {', '.join(BACKBONES)}; got {self.backbone!r}")
        if self.pretrained_weights is not None and self.backbone == "small":
            raise ConfigError("pretrained_weights applies to the resnet18/resnet50 backbones, not 'small'")
        if self.loss_reduction not in ("paper", "supcon"):
            raise ConfigError(f"loss_reduction must be 'paper' or 'supcon', got {self.loss_reduction!r}")
        if self.color_mode not in COLOR_MODES:
            raise ConfigError(f"color_mode must be one of {', '.join(COLOR_MODES)}; got {self.color_mode!r}")
        if self.pace not in PACES:
            raise ConfigError(f"pace must be one of {', '.join(PACES)}; got {self.pace!r}")
        colors = np.asarray(self.path_colors, dtype=np.float64)
        if colors.shape != (2, 3) or colors.min() < 0 or colors.max() > 1:
            raise ConfigError("path_colors must be two RGB triples with values in [0, 1]")
        if not self.views or any(v not in VIEWS for v in self.views) or len(set(self.views)) != len(self.views):
            raise ConfigError(f"views must be distinct names among {', '.join(VIEWS)}; got {self.views!r}")
        if self.virtual_camera not in ("orthographic", "pinhole"):
            raise ConfigError(f"virtual_camera must be 'orthographic' or 'pinhole', got {self.virtual_camera!r}")
        if (
            not isinstance(self.context_length, (int, np.integer))
            or isinstance(self.context_length, bool)
            or self.context_length < 0
        ):
            raise ConfigError(f"context_length must be an integer >= 0, got {self.context_length!r}")
        if self.path_frame not in PATH_FRAMES:
            raise ConfigError(f"path_frame must be one of {', '.join(PATH_FRAMES)}; got {self.path_frame!r}")
        if self.workspace is not None:
            box = np.asarray(self.workspace, dtype=np.float64)
            if box.shape != (2, 3) or not np.isfinite(box).all() or not (box[1] > box[0]).all():
                raise ConfigError("workspace must be ((xmin, ymin, zmin), (xmax, ymax, zmax)) with max > min")
        if len(set(self.image_keys)) != len(self.image_keys):
            raise ConfigError(f"image_keys has duplicates: {self.image_keys!r}")
        unknown = [key for key, _, _ in self.camera_calibration if key not in self.image_keys]
        if unknown:
            raise ConfigError(f"camera_calibration names {unknown} which are not in image_keys {self.image_keys!r}")
        bad = [n for n in self.noise_kinds if n not in NOISE_KINDS]
        if bad or not self.noise_kinds:
            raise ConfigError(
                f"noise_kinds must be a non-empty subset of {', '.join(NOISE_KINDS)}; got {self.noise_kinds!r}"
            )
        if self.n_negative_per_demo > 0 and self.max_compose > len(self.noise_kinds):
            raise ConfigError(
                f"max_compose ({self.max_compose}) exceeds the number of noise kinds ({len(self.noise_kinds)})"
            )

    @property
    def state_based(self) -> bool:
        """True when no camera key is used: white start/end images, the path alone carries signal."""
        return not self.image_keys

    def calibration(self, key: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(K (3, 3), world_to_camera (4, 4)) of image key ``key``, or None when uncalibrated."""
        for name, k, t in self.camera_calibration:
            if name == key:
                return np.asarray(k), np.asarray(t)
        return None

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form (lists, floats, strings) for checkpoints; ``from_dict`` inverts it."""
        out = dataclasses.asdict(self)
        out["camera_calibration"] = [
            [key, [list(r) for r in k], [list(r) for r in t]] for key, k, t in self.camera_calibration
        ]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SelectionConfig:
        return cls(**without_removed(cls, data, "selection"))

    def differences(self, other: SelectionConfig) -> list[str]:
        """Human-readable ``name: mine != theirs`` for each option that differs."""
        return [
            f"{f.name}: {getattr(self, f.name)!r} != {getattr(other, f.name)!r}"
            for f in dataclasses.fields(self)
            if getattr(self, f.name) != getattr(other, f.name)
        ]
