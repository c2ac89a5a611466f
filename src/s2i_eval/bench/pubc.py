"""PUBC baseline (positive-unlabeled behavioural cloning), re-implemented from its description.

Starting from the expert demos D* as the positive set, PUBC repeatedly trains an ensemble of
(observation, action) classifiers "positive vs. unlabeled" (every not-yet-positive pair of the
mixed dataset is a negative: the *full* negative sampler), scores each mixed demo by the mean
probability over its pairs (each member scores the third of the demos it was not trained on), fits a polynomial to the histogram of demo scores and puts
the threshold at its valley (never above ``high_bound``), and moves the demos above it into the
positive set. After the last iteration the positive mixed demos are the training set: PUBC
selects whole trajectories. Hyperparameters follow the paper's appendix table: 3 models,
10 iterations, 20 epochs per iteration, batch 1024, fitting degree 8 (Lift) or 10 (Can, Square),
high bound 0.5. The network (MLP 256x256) and the histogram's 20 bins are ours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2i.errors import ConfigError, DataError


@dataclass(frozen=True)
class PUBCConfig:
    models: int = 3
    iterations: int = 10
    epochs: int = 20
    batch_size: int = 1024
    fit_degree: int = 8
    high_bound: float = 0.5
    hidden: int = 256
    bins: int = 20
    lr: float = 1e-3
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.models, self.iterations, self.epochs, self.batch_size, self.fit_degree, self.bins) < 1:
            raise ConfigError("PUBC's models, iterations, epochs, batch_size, fit_degree and bins must be >= 1")
        if not 0 < self.high_bound <= 1:
            raise ConfigError(f"high_bound must be in (0, 1], got {self.high_bound}")


def histogram_threshold(scores: np.ndarray, degree: int, high_bound: float, bins: int = 20) -> float:
    """The valley of a degree-``degree`` polynomial fitted to the histogram of ``scores`` (N,), <= high_bound."""
    hist, edges = np.histogram(scores, bins=bins, range=(0.0, 1.0))
    centers = 0.5 * (edges[:-1] + edges[1:])
    deg = min(degree, bins - 1)
    coef = np.polynomial.polynomial.polyfit(centers, hist.astype(np.float64), deg)
    grid = np.linspace(0.0, high_bound, 201)
    fitted = np.polynomial.polynomial.polyval(grid, coef)
    # The valley between the low (unlabeled-like) and high (expert-like) modes: the minimum to
    # the right of the low mode's peak (a high-degree fit may dip below zero at the left edge).
    peak = int(np.argmax(fitted))
    return float(grid[peak + int(np.argmin(fitted[peak:]))])


def _train_classifier(x: np.ndarray, y: np.ndarray, cfg: PUBCConfig, seed: int):
    import torch

    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    d = x.shape[1]
    net = torch.nn.Sequential(
        torch.nn.Linear(d, cfg.hidden), torch.nn.ReLU(), torch.nn.Linear(cfg.hidden, cfg.hidden), torch.nn.ReLU(),
        torch.nn.Linear(cfg.hidden, 1),
    )
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    xt, yt = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)
    # positives are few: weight them so both classes count equally in the loss
    pos_weight = torch.tensor(max(1.0, float((y == 0).sum()) / max(1.0, float(y.sum()))))
    loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=pos_weight)
    for _ in range(cfg.epochs):
        perm = torch.randperm(len(xt), generator=g)
        for i in range(0, len(xt), cfg.batch_size):
            idx = perm[i : i + cfg.batch_size]
            opt.zero_grad()
            loss_fn(net(xt[idx]).squeeze(1), yt[idx]).backward()
            opt.step()
    return net


def pubc_select(
    expert_x: np.ndarray, mixed_x: list[np.ndarray], cfg: PUBCConfig = PUBCConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """Which mixed demos PUBC keeps.

    Args:
        expert_x: (Ne, D) (observation, action) features of the expert demos.
        mixed_x: per mixed demo an (Ti, D) feature array.

    Returns:
        ``(keep, scores)``: (N,) bool selected demos and (N,) float final demo scores.
    """
    import torch

    if len(mixed_x) == 0 or len(expert_x) == 0:
        raise DataError("PUBC needs expert pairs and at least one mixed demo")
    all_mixed = np.concatenate(mixed_x)
    mu, sd = all_mixed.mean(0), all_mixed.std(0) + 1e-6  # standardize on the mixed data
    ex = (expert_x - mu) / sd
    mx = [(m - mu) / sd for m in mixed_x]
    owner = np.concatenate([np.full(len(m), i) for i, m in enumerate(mx)])
    flat = np.concatenate(mx)
    keep = np.zeros(len(mx), dtype=bool)
    scores = np.zeros(len(mx))
    # Each ensemble member scores the demos it never saw as negatives (held-out PU scoring):
    # a classifier trained "positive vs. unlabeled" otherwise calls every unlabeled pair negative.
    fold = np.random.default_rng(cfg.seed).permutation(len(mx)) % max(2, cfg.models)
    for it in range(cfg.iterations):
        probs = np.zeros(len(flat))
        for m in range(max(2, cfg.models)):
            train_neg = ~keep[owner] & (fold[owner] != m)
            if not train_neg.any():
                continue
            pos = np.concatenate([ex, flat[keep[owner]]])
            x = np.concatenate([pos, flat[train_neg]])
            y = np.concatenate([np.ones(len(pos)), np.zeros(int(train_neg.sum()))])
            net = _train_classifier(x, y, cfg, seed=cfg.seed * 1000 + it * 10 + m)
            held = fold[owner] == m
            with torch.no_grad():
                probs[held] = torch.sigmoid(net(torch.as_tensor(flat[held], dtype=torch.float32))).squeeze(1).numpy()
        scores = np.bincount(owner, weights=probs, minlength=len(mx)) / np.bincount(owner, minlength=len(mx))
        thr = histogram_threshold(scores, cfg.fit_degree, cfg.high_bound, cfg.bins)
        keep = keep | (scores >= thr)
    return keep, scores
