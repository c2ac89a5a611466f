"""Distance-weighted k-nearest-neighbour voting (paper, section III-C; Dudani 1976).

A segment tau is high quality iff

    sum_{a in N_k+(tau)} exp(-||z_tau - z_a||) / sum_{a in N_k(tau)} exp(-||z_tau - z_a||) >= delta_c

over its k nearest neighbours N_k in the labeled set (experts, positives, negatives), N_k+ being
the positive ones. The vote runs on the *trained* representation, as the paper says (the official
release voted on frozen ImageNet features instead).
"""

from __future__ import annotations

import numpy as np
import torch


def knn_vote(
    query: np.ndarray | torch.Tensor,
    labeled: np.ndarray | torch.Tensor,
    positive: np.ndarray | torch.Tensor,
    k: int = 64,
    chunk_size: int = 2048,
) -> np.ndarray:
    """Weighted positive share of each query's k nearest labeled neighbours.

    Args:
        query: (N, D) representations to score.
        labeled: (M, D) labeled representations.
        positive: (M,) bool, True for experts and positive augmentations.
        k: neighbours; clipped to M.
        chunk_size: queries per distance block, bounding memory to chunk_size x M floats.

    Returns:
        (N,) float64 scores in [0, 1].
    """
    q = torch.as_tensor(np.asarray(query, dtype=np.float64) if not torch.is_tensor(query) else query).double()
    lab = torch.as_tensor(np.asarray(labeled, dtype=np.float64) if not torch.is_tensor(labeled) else labeled).double()
    pos = torch.as_tensor(np.asarray(positive, dtype=bool) if not torch.is_tensor(positive) else positive).bool()
    kk = min(int(k), lab.shape[0])
    out = torch.empty(q.shape[0], dtype=torch.float64)
    for lo in range(0, q.shape[0], chunk_size):
        # Float64 distances: ties and near-ties between neighbours resolve identically run to run.
        d = torch.cdist(q[lo : lo + chunk_size], lab, compute_mode="donot_use_mm_for_euclid_dist")
        dist, idx = torch.topk(d, kk, dim=1, largest=False, sorted=True)
        w = torch.exp(-dist)
        out[lo : lo + chunk_size] = (w * pos[idx]).sum(1) / w.sum(1)
    return out.numpy()
