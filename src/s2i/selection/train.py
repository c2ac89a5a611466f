"""Training the segment model with the two-class supervised contrastive loss (section III-C).

The loss, as printed in the paper, for a batch B with positive part B+ (experts and positive
augmentations) and negative part B- (negative augmentations)::

    L_seg = - 1/|B+| sum_{a in B+} sum_{b in B+ \\ {a}} log( exp(z_a.z_b / t) / sum_{b' in B \\ {a}} exp(z_a.z_b' / t) )
            - 1/|B-| sum_{a in B-} sum_{b in B- \\ {a}} log( ... same ... )

SGD (lr 0.005 in the paper). Training writes a checkpoint after every epoch (model, optimizer,
epoch, losses, the configuration and a fingerprint of the expert data) and resumes from it; the
batch order of epoch e depends only on (seed, e), so a resumed run ends where an uninterrupted one
would.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

from s2i.errors import ConfigError
from s2i.io.atomic import atomic_path
from s2i.selection.config import SelectionConfig, torch_load_reason

CHECKPOINT_FORMAT = "s2i.selection.train/1"


def supcon_two_class_loss(
    z: torch.Tensor, positive: torch.Tensor, temperature: float, reduction: str = "paper"
) -> torch.Tensor:
    """The two-class supervised contrastive loss L_seg (section III-C equation).

    Args:
        z: (B, D) L2-normalised representations.
        positive: (B,) bool, True for B+ (experts and positive augmentations).
        temperature: t.
        reduction: ``"paper"`` divides each class's sum over (anchor, same-class partner) pairs by
            the class size |B+| or |B-| as printed; ``"supcon"`` divides each anchor's sum by its
            number of partners and averages over anchors (Khosla et al., L^sup_out).

    Returns:
        Scalar loss; 0 (with a graph) when no class has two members in the batch.
    """
    if reduction not in ("paper", "supcon"):
        raise ConfigError(f"loss reduction must be 'paper' or 'supcon', got {reduction!r}")
    b = z.shape[0]
    sim = z @ z.T / temperature
    eye = torch.eye(b, dtype=torch.bool, device=z.device)
    # log softmax over b' != a: the diagonal is excluded from the denominator.
    log_prob = sim - torch.logsumexp(sim.masked_fill(eye, float("-inf")), dim=1, keepdim=True)
    pos = positive.view(-1, 1)
    same = (pos == pos.T) & ~eye
    pair_sum = (log_prob * same).sum(dim=1)  # (B,) sum over partners b of log p(b | a)
    partners = same.sum(dim=1)
    if reduction == "supcon":
        has = partners > 0
        if not has.any():
            return z.sum() * 0.0
        return -(pair_sum[has] / partners[has]).mean()
    loss = z.sum() * 0.0
    for cls in (True, False):
        members = positive == cls
        n = int(members.sum())
        if n > 1:
            loss = loss - pair_sum[members].sum() / n
    return loss


def _fingerprint_matches(ckpt: dict, config: SelectionConfig, fingerprint: str, path: Path) -> None:
    if ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ConfigError(f"{path} is not an s2i selection training checkpoint (format {ckpt.get('format')!r})")
    theirs = SelectionConfig.from_dict(ckpt["config"])
    diff = config.differences(theirs)
    if diff:
        raise ConfigError(
            f"checkpoint {path} was written with another configuration ({'; '.join(diff)}); "
            "use the same options to resume, or delete it (or use another checkpoint path) to start afresh"
        )
    if ckpt.get("fingerprint") != fingerprint:
        raise ConfigError(
            f"checkpoint {path} was trained on other expert segments; delete it (or use another checkpoint "
            "path) to train on these, or the same expert demos to resume"
        )


def train_encoder(
    model: nn.Module,
    start: torch.Tensor,
    end: torch.Tensor | None,
    positive: torch.Tensor,
    config: SelectionConfig,
    checkpoint: str | Path | None = None,
    fingerprint: str = "",
    progress: bool = False,
    on_epoch: Callable[[int, float], None] | None = None,
) -> list[float]:
    """Train ``model`` in place; return the mean loss of every epoch (resumed ones included).

    Args:
        model: a ``SegmentEncoder``.
        start: (N, Cs, S, S) uint8 start-branch inputs.
        end: (N, Ce, S, S) uint8 end-branch inputs, or None (shared white image).
        positive: (N,) bool labels.
        checkpoint: file written after every epoch and resumed from when it exists.
        fingerprint: identifies the training data; a checkpoint with another one is refused.
        progress: show a rich progress bar.
        on_epoch: called with (epoch, mean loss) after each epoch.
    """
    n = start.shape[0]
    opt = torch.optim.SGD(model.parameters(), lr=config.lr, momentum=config.momentum, weight_decay=config.weight_decay)
    losses: list[float] = []
    first_epoch = 0
    ckpt_path = Path(checkpoint) if checkpoint is not None else None
    if ckpt_path is not None and ckpt_path.exists():
        try:
            ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - torch raises several types for a damaged file
            raise ConfigError(
                f"the training state {ckpt_path} cannot be loaded ({torch_load_reason(exc)}); delete it "
                "to train from the start"
            ) from None
        _fingerprint_matches(ckpt, config, fingerprint, ckpt_path)
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        losses = list(ckpt["losses"])
        first_epoch = int(ckpt["epoch"]) + 1
    bs = min(config.batch_size, n)
    batches_per_epoch = max(1, n // bs)  # the last partial batch is dropped (a class may be alone in it)

    bar = None
    if progress and first_epoch < config.epochs:
        from s2i.progress import progress_bar

        bar = progress_bar(fields=("loss {task.fields[loss]}",), elapsed=False, remaining=True, transient=True)
        task = bar.add_task("selection: training", total=(config.epochs - first_epoch) * batches_per_epoch, loss="-")
        bar.start()
    try:
        model.train()
        for epoch in range(first_epoch, config.epochs):
            gen = torch.Generator().manual_seed(config.seed * 1_000_003 + epoch)
            order = torch.randperm(n, generator=gen)
            total = 0.0
            for bi in range(batches_per_epoch):
                idx = order[bi * bs : (bi + 1) * bs]
                z = model(start[idx], None if end is None else end[idx])
                loss = supcon_two_class_loss(z, positive[idx], config.temperature, config.loss_reduction)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += float(loss.detach())
                if bar is not None:
                    bar.update(task, advance=1, loss=f"{total / (bi + 1):.3f}")
            losses.append(total / batches_per_epoch)
            if ckpt_path is not None:
                state = {
                    "format": CHECKPOINT_FORMAT,
                    "config": config.to_dict(),
                    "fingerprint": fingerprint,
                    "epoch": epoch,
                    "model": model.state_dict(),
                    "optimizer": opt.state_dict(),
                    "losses": losses,
                    "time": time.time(),
                }
                with atomic_path(ckpt_path) as tmp:
                    torch.save(state, tmp)
            if on_epoch is not None:
                on_epoch(epoch, losses[-1])
    finally:
        if bar is not None:
            bar.stop()
    model.eval()
    return losses
