"""Newer demo-level curation methods as benchmark peers: smoothness (SAL) and DemInf.

Both score whole demos from the data alone (no policy rollouts) and keep the best-scored share;
they discard data where S2I repairs it.

* **SAL** (spectral arc length, Balasubramanian et al. 2015, "SPARC"; used for demo filtering by
  "rinse", 2026): the arc length of the normalized Fourier magnitude spectrum of the
  end-effector speed profile, up to an adaptive cut-off frequency. Smooth, single-peaked speed
  profiles have a short spectrum (SAL near -1.5); tremor, hesitation and corrective sub-moves
  lengthen it (more negative). rinse reports +16% on RoboMimic keeping one sixth of the data,
  the default here.
* **DemInf** (Hejna et al. 2025, "Robot Data Curation with Mutual Information Estimators"): a
  demo's score is its samples' average contribution to the KSG k-nearest-neighbour estimate of
  the mutual information I(S; A) between (VAE-embedded) states and action chunks: states that
  are diverse and actions that are predictable from them score high. The fraction DemInf keeps
  on RoboMimic is not stated in the material we read; the default keeps the better half.

Written from the papers' descriptions, not from their code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from s2i.errors import ConfigError, DataError

# --------------------------------------------------------------------------------------------
# SAL


def spectral_arc_length(speed: np.ndarray, fs: float = 20.0, max_freq: float = 10.0, amp_threshold: float = 0.05,
                        pad_level: int = 4) -> float:
    """SPARC of one speed profile (Balasubramanian et al. 2015); 0 for a profile with no motion.

    Args:
        speed: (T,) speed samples (any unit; the spectrum is normalized by its DC value).
        fs: sampling rate in Hz (robosuite's control rate: 20).
        max_freq: upper bound of the cut-off frequency, Hz.
        amp_threshold: the cut-off is the highest frequency <= ``max_freq`` whose normalized
            magnitude is at least this.
        pad_level: zero-padding to ``2**(ceil(log2 T) + pad_level)`` samples (finer spectrum).

    Returns:
        The negative arc length ``-sum sqrt((d f / f_c)^2 + (d |V|)^2)`` over ``[0, f_c]``.
    """
    v = np.asarray(speed, dtype=np.float64)
    if v.ndim != 1 or len(v) < 2:
        raise DataError(f"SAL needs a (T,) speed profile with T >= 2, got shape {v.shape}")
    n = int(2 ** (np.ceil(np.log2(len(v))) + pad_level))
    mag = np.abs(np.fft.rfft(v, n))
    if mag[0] <= 0:
        return 0.0
    mag = mag / mag[0]
    freq = np.fft.rfftfreq(n, d=1.0 / fs)
    band = freq <= max_freq
    freq, mag = freq[band], mag[band]
    above = np.flatnonzero(mag >= amp_threshold)
    cut = above[-1] + 1
    freq, mag = freq[:cut], mag[:cut]
    if len(freq) < 2:
        return 0.0
    df = np.diff(freq) / freq[-1]
    return float(-np.sum(np.sqrt(df**2 + np.diff(mag) ** 2)))


def sal_scores(positions: Sequence[np.ndarray], fs: float = 20.0) -> np.ndarray:
    """(N,) SAL of each demo's end-effector speed profile; positions: N arrays of (T, 3)."""
    out = []
    for p in positions:
        speed = np.linalg.norm(np.diff(np.asarray(p, dtype=np.float64), axis=0), axis=1) * fs
        out.append(spectral_arc_length(speed, fs))
    return np.asarray(out)


# --------------------------------------------------------------------------------------------
# DemInf


def _digamma(x: np.ndarray) -> np.ndarray:
    from scipy.special import digamma

    return digamma(x)


def _pairwise_max_counts(zs: np.ndarray, za: np.ndarray, k: int, block: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """KSG counts for every sample: n_s and n_a within the joint k-NN radius (max-norm of the two spaces)."""
    n = len(zs)
    ns, na = np.empty(n, np.int64), np.empty(n, np.int64)
    sq_s, sq_a = np.einsum("ij,ij->i", zs, zs), np.einsum("ij,ij->i", za, za)

    def dist(z, sq, lo, hi):  # |a-b|^2 = |a|^2 + |b|^2 - 2 a.b, one matrix product per block
        return np.sqrt(np.maximum(sq[lo:hi, None] + sq[None] - 2.0 * z[lo:hi] @ z.T, 0.0))

    for lo in range(0, n, block):
        hi = min(n, lo + block)
        ds, da = dist(zs, sq_s, lo, hi), dist(za, sq_a, lo, hi)
        ds[np.arange(hi - lo), np.arange(lo, hi)] = 0.0
        da[np.arange(hi - lo), np.arange(lo, hi)] = 0.0
        dj = np.maximum(ds, da)
        dj[np.arange(hi - lo), np.arange(lo, hi)] = np.inf  # a sample is not its own neighbour
        eps = np.partition(dj, k - 1, axis=1)[:, k - 1][:, None]
        ns[lo:hi] = (ds < eps).sum(axis=1) - 1  # minus the sample itself (distance 0)
        na[lo:hi] = (da < eps).sum(axis=1) - 1
    return ns, na


def ksg_contributions(zs: np.ndarray, za: np.ndarray, k: int = 5) -> np.ndarray:
    """(N,) per-sample terms of the KSG estimator (Kraskov et al. 2004, estimator 1).

    ``I(S; A) ~ mean_i [psi(k) + psi(N) - psi(n_s,i + 1) - psi(n_a,i + 1)]``, where n_s,i and
    n_a,i count the samples closer than sample i's k-th joint neighbour in each space.

    Args:
        zs: (N, Ds) state embeddings; za: (N, Da) action embeddings, row i of both one sample.

    Returns:
        (N,) contributions; their mean is the estimate (nats).
    """
    zs, za = np.asarray(zs, np.float64), np.asarray(za, np.float64)
    if zs.ndim != 2 or za.ndim != 2 or len(zs) != len(za):
        raise DataError(f"KSG needs (N, Ds) and (N, Da) arrays of one length, got {zs.shape} and {za.shape}")
    if not 1 <= k < len(zs):
        raise ConfigError(f"KSG needs 1 <= k < N samples, got k={k}, N={len(zs)}")
    ns, na = _pairwise_max_counts(zs, za, k)
    n = len(zs)
    return _digamma(k) + _digamma(n) - _digamma(ns + 1) - _digamma(na + 1)


@dataclass(frozen=True)
class DemInfConfig:
    """DemInf's options (defaults are ours, sized for the CPU; the paper's VAEs are larger).

    Attributes:
        chunk: actions are embedded as chunks of this many steps (the paper scores action chunks).
        latent: VAE latent size for states and for action chunks.
        k: neighbours of the KSG estimator.
        epochs, lr, beta: VAE training (beta weights the KL term).
    """

    chunk: int = 4
    latent: int = 8
    k: int = 5
    epochs: int = 300
    lr: float = 1e-3
    beta: float = 1e-2
    seed: int = 0


def _vae_embed(x: np.ndarray, cfg: DemInfConfig) -> np.ndarray:
    """(N, latent) posterior means of a small VAE fitted to standardized (N, D) ``x``."""
    import torch
    from torch import nn

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny MLP: more threads only add contention, the more so on a busy machine
    try:
        return _fit_vae(torch, nn, x, cfg)
    finally:
        torch.set_num_threads(threads)


def _fit_vae(torch, nn, x: np.ndarray, cfg: DemInfConfig) -> np.ndarray:
    torch.manual_seed(cfg.seed)
    x = (x - x.mean(0)) / (x.std(0) + 1e-8)
    xt = torch.as_tensor(x, dtype=torch.float32)
    d, h = x.shape[1], 128
    enc = nn.Sequential(nn.Linear(d, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 2 * cfg.latent))
    dec = nn.Sequential(nn.Linear(cfg.latent, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, d))
    opt = torch.optim.Adam([*enc.parameters(), *dec.parameters()], lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    batch = min(256, len(xt))
    for _ in range(cfg.epochs):
        for idx in torch.randperm(len(xt), generator=gen).split(batch):
            mu, logvar = enc(xt[idx]).chunk(2, dim=1)
            z = mu + torch.randn(mu.shape, generator=gen) * (0.5 * logvar).exp()
            rec = ((dec(z) - xt[idx]) ** 2).sum(1).mean()
            kl = (-0.5 * (1 + logvar - mu**2 - logvar.exp()).sum(1)).mean()
            opt.zero_grad()
            (rec + cfg.beta * kl).backward()
            opt.step()
    with torch.no_grad():
        return enc(xt).chunk(2, dim=1)[0].numpy().astype(np.float64)


def action_chunks(actions: np.ndarray, chunk: int) -> np.ndarray:
    """(T, chunk * Da): step t's actions a_t .. a_{t+chunk-1}, the last one repeated past the end."""
    a = np.asarray(actions, dtype=np.float64)
    idx = np.minimum(np.arange(len(a))[:, None] + np.arange(chunk)[None], len(a) - 1)
    return a[idx].reshape(len(a), -1)


def deminf_scores(states: Sequence[np.ndarray], actions: Sequence[np.ndarray], config: DemInfConfig = DemInfConfig()) -> np.ndarray:
    """(N,) DemInf score of each demo: the mean KSG contribution of its (state, action chunk) samples.

    Args:
        states: N arrays (T_i, Ds) of low-dim observations; actions: N arrays (T_i, Da).
    """
    if len(states) != len(actions) or not states:
        raise DataError("DemInf needs one state and one action array per demo")
    s = np.concatenate(states).astype(np.float64)
    a = np.concatenate([action_chunks(x, config.chunk) for x in actions])
    zs, za = _vae_embed(s, config), _vae_embed(a, config)
    contrib = ksg_contributions(zs, za, config.k)
    ends = np.cumsum([len(x) for x in states])[:-1]
    return np.array([c.mean() for c in np.split(contrib, ends)])


def keep_best(scores: np.ndarray, fraction: float) -> np.ndarray:
    """(N,) bool: the ``ceil(fraction * N)`` best-scored demos (at least one); ties keep the earlier demo."""
    if not 0.0 < fraction <= 1.0:
        raise ConfigError(f"keep fraction must lie in (0, 1], got {fraction}")
    scores = np.asarray(scores, dtype=np.float64)
    n_keep = max(1, int(np.ceil(fraction * len(scores))))
    order = np.argsort(-scores, kind="stable")
    keep = np.zeros(len(scores), dtype=bool)
    keep[order[:n_keep]] = True
    return keep
