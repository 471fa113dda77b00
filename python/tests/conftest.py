"""Shared helpers of the Python tests."""

import itertools
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
"""The repository's root (the shipped models live in www/models)."""


def exact_qp(y, G, h, w):
    """The QP's minimiser by enumerating active sets (independent of the solver under test):
    for each set of linearly independent rows, the KKT point with those rows tight; the feasible
    one with non-negative multipliers is the unique minimiser of the strictly convex problem.
    Returns (z, λ) or None when the rows are infeasible."""
    y, G, h, w = (np.asarray(a, dtype=np.float64) for a in (y, G, h, w))
    n, r = y.size, h.size
    best = None
    for k in range(0, min(n, r) + 1):
        for S in itertools.combinations(range(r), k):
            S = list(S)
            GS = G[S]
            if k and np.linalg.matrix_rank(GS) < k:
                continue
            Hinv = 1.0 / w
            if k:
                # λ_S = (G_S H⁻¹ G_Sᵀ)⁻¹ (G_S y − h_S), z = y − H⁻¹ G_Sᵀ λ_S
                M = (GS * Hinv) @ GS.T
                lam_S = np.linalg.solve(M, GS @ y - h[S])
                z = y - Hinv * (GS.T @ lam_S)
            else:
                lam_S = np.zeros(0)
                z = y.copy()
            scale = 1.0 + np.abs(h) + np.abs(G).sum(1) * (1.0 + np.abs(z).max())
            if np.all(lam_S >= -1e-9 * (1 + np.abs(lam_S).max(initial=0))) and np.all(G @ z - h <= 1e-9 * scale):
                lam = np.zeros(r)
                lam[S] = lam_S
                obj = 0.5 * np.sum(w * (z - y) ** 2)
                if best is None or obj < best[0] - 1e-12:
                    best = (obj, z, lam)
    return None if best is None else (best[1], best[2])


def random_problem(rng, n=2, r=4, feasible=True):
    """A random QP whose rows hold at a random point (when ``feasible``)."""
    y = rng.normal(size=n) * 3
    G = rng.normal(size=(r, n))
    inside = rng.normal(size=n)
    h = G @ inside + (rng.uniform(0.1, 2.0, size=r) if feasible else -rng.uniform(0.1, 2.0, size=r))
    w = rng.uniform(0.5, 3.0, size=n)
    return y, G, h, w
