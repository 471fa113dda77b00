"""The QP layer: ``minimise ½ (ŷ − y)ᵀ diag(w) (ŷ − y)  subject to  G ŷ ≤ h``.

Solved exactly by the core's dense active-set solver (rows normalised, so badly scaled rows are
handled). When the rows are jointly infeasible the non-hard rows are loosened by the smallest
common slack ``s*`` and the result says so (``relaxed``, ``slack``), as in the Rust core.

Every argument may carry a leading batch dimension; unbatched ones are broadcast. The GIL is
released while a batch is solved (in parallel from 64 problems on).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _dcbf

__all__ = ["Solution", "solve", "backward"]


@dataclass(frozen=True)
class Solution:
    """A solved batch (or one problem, when no argument had a batch dimension)."""

    yhat: np.ndarray
    """The minimiser ``ŷ``, ``(B, n)`` or ``(n,)``."""
    lam: np.ndarray
    """Multipliers ``λ ≥ 0`` of the rows as posed, ``(B, r)`` or ``(r,)``."""
    active: np.ndarray
    """Rows in the final active set (bool), ``(B, r)`` or ``(r,)``."""
    relaxed: np.ndarray
    """Whether the rows had to be loosened (bool), ``(B,)`` or a 0-d array."""
    slack: np.ndarray
    """The common loosening ``s*`` (0 where solved as posed), ``(B,)`` or 0-d."""
    iterations: np.ndarray
    """Active-set changes, summed over the phases."""
    batched: bool = True


def _batch(y, G, h, weights, hard):
    y = np.asarray(y, dtype=np.float64)
    G = np.asarray(G, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    if y.ndim not in (1, 2):
        raise _dcbf.DcbfError(f"y must have shape (n,) or (B, n), got {y.shape}")
    if G.ndim not in (2, 3):
        raise _dcbf.DcbfError(f"G must have shape (r, n) or (B, r, n), got {G.shape}")
    if h.ndim not in (1, 2):
        raise _dcbf.DcbfError(f"h must have shape (r,) or (B, r), got {h.shape}")
    n, r = y.shape[-1], G.shape[-2]
    weights = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    hard = np.zeros(r, dtype=bool) if hard is None else np.asarray(hard, dtype=bool)
    batched = y.ndim == 2 or G.ndim == 3 or h.ndim == 2 or weights.ndim == 2 or hard.ndim == 2
    sizes = {a.shape[0] for a, d in ((y, 2), (G, 3), (h, 2), (weights, 2), (hard, 2)) if a.ndim == d}
    if len(sizes) > 1:
        raise _dcbf.DcbfError(f"the batch dimensions disagree: {sorted(sizes)}")
    b = sizes.pop() if sizes else 1

    def lift(a, shape, name):
        if a.shape == (b,) + shape:  # already batched: no broadcast (the common case)
            return a if a.flags.c_contiguous else np.ascontiguousarray(a)
        try:
            return np.ascontiguousarray(np.broadcast_to(a, (b,) + shape))
        except ValueError:
            raise _dcbf.DcbfError(
                f"{name} has shape {a.shape}, expected {shape} or {(b,) + shape}"
            ) from None

    arrays = (
        lift(y, (n,), "y"),
        lift(G, (r, n), "G"),
        lift(h, (r,), "h"),
        lift(weights, (n,), "weights"),
        lift(hard, (r,), "hard"),
    )
    return arrays, batched


def _unbatch(a, batched):
    return a if batched else a[0]


def solve(y, G, h, weights=None, hard=None) -> Solution:
    """Solves the QP (or each of a batch).

    ``y``: ``(n,)`` or ``(B, n)``; ``G``: ``(r, n)`` or ``(B, r, n)``; ``h``: ``(r,)`` or
    ``(B, r)``; ``weights``: the diagonal of ``H`` (default ones), ``(n,)`` or ``(B, n)``;
    ``hard``: rows that are never loosened (bool, default none), ``(r,)`` or ``(B, r)``.
    Non-finite data, a non-positive weight or hard rows that cannot all hold raise
    :class:`dcbf.DcbfError` naming the problem of the batch.
    """
    (y, G, h, w, hard), batched = _batch(y, G, h, weights, hard)
    yhat, lam, active, relaxed, slack, iterations = _dcbf.qp_solve(y, G, h, w, hard)
    return Solution(
        *(_unbatch(a, batched) for a in (yhat, lam, active, relaxed, slack, iterations)),
        batched=batched,
    )


def backward(y, G, h, grad, weights=None, hard=None, solution: Solution | None = None):
    """The gradients ``(∂L/∂y, ∂L/∂G, ∂L/∂h, ∂L/∂w)`` of a loss ``L`` with ``grad = ∂L/∂ŷ``.

    Implicit differentiation of the KKT conditions on the active rows (OptNet), of the layer as
    it computes (a relaxed solve's loosened rows and its slack included). ``solution``: the
    result of :func:`solve` on the same data (solved again when omitted).
    """
    (y, G, h, w, hard), batched = _batch(y, G, h, weights, hard)
    b, n = y.shape
    r = h.shape[1]
    grad = np.asarray(grad, dtype=np.float64)
    try:
        grad = np.ascontiguousarray(np.broadcast_to(grad, (b, n)))
    except ValueError:
        raise _dcbf.DcbfError(f"grad has shape {grad.shape}, expected {(b, n)}") from None
    if solution is None:
        yhat, lam, active, _, slack, _ = _dcbf.qp_solve(y, G, h, w, hard)
    else:
        shaped = lambda a, shape, dtype: np.ascontiguousarray(np.reshape(np.asarray(a, dtype=dtype), shape))
        yhat = shaped(solution.yhat, (b, n), np.float64)
        lam = shaped(solution.lam, (b, r), np.float64)
        active = shaped(solution.active, (b, r), bool)
        slack = shaped(solution.slack, (b,), np.float64)
    dy, dG, dh, dw = _dcbf.qp_backward(y, G, h, w, hard, yhat, lam, active, slack, grad)
    return tuple(_unbatch(a, batched) for a in (dy, dG, dh, dw))
