"""The segment model (paper, section III-C): two image branches, projected and concatenated.

``z = normalize([proj_s(f_s(start_with_path)), proj_e(f_e(end))])`` with one backbone per branch
(ResNet-50 in the paper; ResNet-18 or a small CNN here for the CPU) and a two-layer projection
per branch to half of ``embedding_dim`` each.

For state-based data every end image is the same white image, so its branch is evaluated once
per forward pass on that image and broadcast -- the same function as feeding it per segment, at
half the cost.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from s2i.errors import ConfigError, MissingDependencyError
from s2i.selection.config import SelectionConfig, torch_load_reason

# ImageNet statistics: what the torchvision ResNets expect (kept for the small CNN too, so that
# inputs look alike whatever the backbone).
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


class SmallCNN(nn.Module):
    """A CPU-sized CNN: four stride-2 3x3 conv stages (BN, ReLU), an extra 3x3 conv in the two
    low-resolution stages; features = [avg-pool, max-pool].

    Channels (16, 32, 64, 128) for ``width=16``; ~9 M multiply-adds per 64 px image. The extra
    convs sit where the maps are small (8 px, 4 px), which is where they are cheap. Max-pooling
    alongside the mean matters for thin paths on a mostly white canvas: a short jitter burst
    lights a few pixels, which a mean alone dilutes.

    Input (B, C, S, S) -> output (B, 16 * width).
    """

    def __init__(self, in_channels: int, width: int = 16) -> None:
        super().__init__()
        chans = [in_channels, width, 2 * width, 4 * width, 8 * width]
        layers: list[nn.Module] = []
        for stage, (cin, cout) in enumerate(zip(chans[:-1], chans[1:])):
            layers += [
                nn.Conv2d(cin, cout, 3, stride=2, padding=1, bias=False),
                nn.BatchNorm2d(cout),
                nn.ReLU(inplace=True),
            ]
            if stage >= 2:
                layers += [nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
        self.body = nn.Sequential(*layers)
        self.out_dim = 2 * chans[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.body(x)
        return torch.cat([h.mean(dim=(2, 3)), h.amax(dim=(2, 3))], dim=1)


def _resnet(name: str, in_channels: int, weights_path: str | None) -> tuple[nn.Module, int]:
    try:
        import torchvision
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError("the ResNet backbones need torchvision: pip install 's2i[select]'") from exc
    net = getattr(torchvision.models, name)(weights=None)
    if weights_path is not None:
        path = Path(weights_path)
        if not path.is_file():
            raise ConfigError(f"pretrained_weights {path} is not a file; give a local torchvision {name} state dict")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - torch raises several types for a foreign file
            raise ConfigError(
                f"pretrained_weights {path} cannot be loaded ({torch_load_reason(exc)}); give a local "
                f"torchvision {name} state dict (a file of tensors only)"
            ) from None
        state = {k: v for k, v in state.items() if not k.startswith("fc.")}
        missing, unexpected = net.load_state_dict(state, strict=False)
        if unexpected or [m for m in missing if not m.startswith("fc.")]:
            raise ConfigError(
                f"pretrained_weights {path} does not fit torchvision's {name}: "
                f"missing {missing[:3]}, unexpected {unexpected[:3]}"
            )
    if in_channels != 3:
        old = net.conv1
        conv = nn.Conv2d(in_channels, old.out_channels, old.kernel_size, old.stride, old.padding, bias=False)
        with torch.no_grad():
            # Tile the RGB filters over the extra channel groups, scaled so that the response to
            # an image repeated in every group equals the pretrained one.
            reps = -(-in_channels // 3)
            conv.weight.copy_(old.weight.repeat(1, reps, 1, 1)[:, :in_channels] * (3.0 / in_channels))
        net.conv1 = conv
    dim = net.fc.in_features
    net.fc = nn.Identity()
    return net, dim


def build_backbone(name: str, in_channels: int, weights_path: str | None = None) -> tuple[nn.Module, int]:
    """A feature extractor and its output size.

    Args:
        name: ``"small"``, ``"resnet18"`` or ``"resnet50"``.
        in_channels: input channels (3 per view or per camera key).
        weights_path: local torchvision state dict for a ResNet (never downloaded).
    """
    if name == "small":
        net = SmallCNN(in_channels)
        return net, net.out_dim
    return _resnet(name, in_channels, weights_path)


class SegmentEncoder(nn.Module):
    """Two-branch segment encoder: (start (B, Cs, S, S), end (B, Ce, S, S) | None) -> z (B, D).

    ``end=None`` stands for the shared white end image of state-based data.
    """

    mean: torch.Tensor  # buffers (register_buffer in __init__)
    std: torch.Tensor

    def __init__(self, config: SelectionConfig, start_channels: int, end_channels: int) -> None:
        super().__init__()
        self.start_net, fs = build_backbone(config.backbone, start_channels, config.pretrained_weights)
        self.end_net, fe = build_backbone(config.backbone, end_channels, config.pretrained_weights)
        half = config.embedding_dim // 2
        self.start_proj = nn.Sequential(nn.Linear(fs, fs), nn.ReLU(inplace=True), nn.Linear(fs, half))
        self.end_proj = nn.Sequential(nn.Linear(fe, fe), nn.ReLU(inplace=True), nn.Linear(fe, half))
        self.image_size = config.image_size
        self.end_channels = end_channels
        c = max(start_channels, end_channels)
        reps = -(-c // 3)
        self.register_buffer("mean", torch.tensor(_MEAN).repeat(reps)[:c].view(1, -1, 1, 1))
        self.register_buffer("std", torch.tensor(_STD).repeat(reps)[:c].view(1, -1, 1, 1))

    def _normalize(self, x: torch.Tensor) -> torch.Tensor:
        """uint8 (B, C, S, S) -> float normalised with per-channel ImageNet statistics."""
        c = x.shape[1]
        x = x.float() / 255.0
        # channels_last: the CPU convolution kernels run faster on it.
        return ((x - self.mean[:, :c]) / self.std[:, :c]).contiguous(memory_format=torch.channels_last)

    def forward(self, start: torch.Tensor, end: torch.Tensor | None = None) -> torch.Tensor:
        hs = self.start_proj(self.start_net(self._normalize(start)))
        if end is None:
            # Two copies: BatchNorm in training mode needs more than one value per channel.
            white = torch.full(
                (2, self.end_channels, self.image_size, self.image_size), 255, dtype=torch.uint8, device=start.device
            )
            he = self.end_proj(self.end_net(self._normalize(white)))[:1].expand(hs.shape[0], -1)
        else:
            he = self.end_proj(self.end_net(self._normalize(end)))
        return F.normalize(torch.cat([hs, he], dim=1), dim=1)
