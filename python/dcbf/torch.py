"""PyTorch: the QP layer as a ``torch.autograd.Function``, a drop-in for qpth's ``QPFunction``.

qpth solves ``min ½ zᵀQz + pᵀz  s.t.  Gz ≤ h, Az = b`` by a batched interior-point method; with
a diagonal ``Q`` (identity or diagonal, as in BarrierNet layers) that is dcbf's QP with
``H = diag(Q)`` and reference ``y = −p / diag(Q)``, which :mod:`dcbf.qp` solves exactly::

    from dcbf.torch import QPFunction           # instead of: from qpth.qp import QPFunction
    z = QPFunction(verbose=-1)(Q, p, G, h, e, e)  # e = torch.Tensor(): no equality rows

The same argument layout and broadcasting as qpth (each of ``Q (n, n)|(B, n, n)``,
``p (n,)|(B, n)``, ``G (m, n)|(B, m, n)``, ``h (m,)|(B, m)``), the output ``(B, n)`` (``B = 1``
when nothing is batched), in ``p``'s dtype and device; the solve runs in float64 on the CPU.
Differences, on purpose: ``Q`` must be diagonal (a clear error otherwise); equality rows are not
supported; jointly infeasible rows are loosened by the smallest common slack instead of
returning an unconverged point, and ``QPFunction.last_solution`` says where (``relaxed``,
``slack``); ``hard=`` marks rows that are never loosened.

Gradients: ``∂L/∂p``, ``∂L/∂h``, ``∂L/∂G`` and the diagonal of ``∂L/∂Q`` are the core's implicit
backward, exact also for a relaxed solve; ``∂L/∂Q``'s off-diagonal entries are OptNet's
``½(d_z zᵀ + z d_zᵀ)`` at a solve as posed.
"""

from __future__ import annotations

import numpy as np
import torch

from . import qp as _qp
from ._dcbf import DcbfError

__all__ = ["BarrierQP", "QPFunction", "barrier_qp"]


def _np(t):
    return t.detach().to("cpu", torch.float64).numpy()


def _diagonal(Q):
    """The diagonal of ``Q`` (numpy, float64), or an error when ``Q`` is not diagonal."""
    Qn = _np(Q)
    idx = np.arange(Qn.shape[-1])
    d = Qn[..., idx, idx]
    if np.count_nonzero(Qn) != np.count_nonzero(d):
        raise DcbfError("Q must be diagonal (dcbf's QP weighs each variable on its own)")
    return d


def _sum_to(grad, shape):
    """Sums a batched gradient over the batch when its input had none."""
    return grad.sum(0) if grad.dim() > len(shape) else grad


class BarrierQP(torch.autograd.Function):
    """``BarrierQP.apply(Q, p, G, h, hard, holder)``: see the module's docs and
    :func:`barrier_qp`, which is the convenient entry point."""

    @staticmethod
    def forward(ctx, Q, p, G, h, hard=None, holder=None):
        for name, t, dims in (("Q", Q, (2, 3)), ("p", p, (1, 2)), ("G", G, (2, 3)), ("h", h, (1, 2))):
            if t.dim() not in dims:
                raise DcbfError(f"{name} has {t.dim()} dimensions, expected one of {dims}")
        q = _diagonal(Q)
        pn, Gn, hn = _np(p), _np(G), _np(h)
        b = max(a.shape[0] if a.ndim == d else 1 for a, d in ((q, 2), (pn, 2), (Gn, 3), (hn, 2)))
        n, m = pn.shape[-1], Gn.shape[-2]
        lift = lambda a, shape: a if a.shape == shape else np.broadcast_to(a, shape)
        try:
            q = lift(q, (b, n))
            y = -lift(pn, (b, n)) / q
            Gb = lift(Gn, (b, m, n))
            hb = lift(hn, (b, m))
        except ValueError as e:
            raise DcbfError(f"the shapes of Q, p, G and h do not agree: {e}") from None
        hard_np = None if hard is None else np.asarray(hard.cpu() if torch.is_tensor(hard) else hard, dtype=bool)
        sol = _qp.solve(y, Gb, hb, weights=q, hard=hard_np)
        if holder is not None:
            holder.append(sol)
        ctx.data = (y, Gb, hb, q, hard_np, sol)
        ctx.shapes = (Q.shape, p.shape, G.shape, h.shape)
        return torch.as_tensor(sol.yhat, dtype=p.dtype, device=p.device)

    @staticmethod
    def backward(ctx, grad):
        y, G, h, q, hard, sol = ctx.data
        shape_q, shape_p, shape_g, shape_h = ctx.shapes
        dy, dG, dh, dw = _qp.backward(y, G, h, _np(grad), weights=q, hard=hard, solution=sol)
        dz = -dy / q  # ∂L/∂p, since y = −p/q
        dQ = 0.5 * (dz[:, :, None] * sol.yhat[:, None, :] + sol.yhat[:, :, None] * dz[:, None, :])
        idx = np.arange(q.shape[1])
        dQ[:, idx, idx] = dw - dy * y / q  # exact, also through a relaxation
        like = lambda a: torch.as_tensor(a, dtype=grad.dtype, device=grad.device)
        return (
            _sum_to(like(dQ), shape_q),
            _sum_to(like(dz), shape_p),
            _sum_to(like(dG), shape_g),
            _sum_to(like(dh), shape_h),
            None,
            None,
        )


def _no_equality(A, b):
    for name, t in (("A", A), ("b", b)):
        if t is not None and (t.numel() if torch.is_tensor(t) else np.size(t)) > 0:
            raise DcbfError(f"equality constraints ({name}) are not supported: pass an empty tensor")


def barrier_qp(Q, p, G, h, A=None, b=None, *, hard=None, holder=None):
    """``argmin_z ½ zᵀQz + pᵀz  s.t.  Gz ≤ h`` for a diagonal ``Q``, differentiable; ``(B, n)``."""
    _no_equality(A, b)
    return BarrierQP.apply(Q, p, G, h, hard, holder)


class QPFunction:
    """qpth's ``QPFunction(...)(Q, p, G, h, A, b)``, solved exactly by dcbf.

    qpth's solver options (``eps``, ``verbose``, ``maxIter``, ``notImprovedLim``, ``solver``,
    ``check_Q_spd``) are accepted and have no effect: the active-set solve is exact.
    ``hard``: rows never loosened (bool, ``(m,)`` or ``(B, m)``).
    """

    def __init__(self, eps=1e-12, verbose=0, notImprovedLim=3, maxIter=20, solver=None, check_Q_spd=True, *, hard=None):
        self.hard = hard
        self.last_solution: _qp.Solution | None = None

    def __call__(self, Q, p, G, h, A=None, b=None):
        holder = []
        z = barrier_qp(Q, p, G, h, A, b, hard=self.hard, holder=holder)
        self.last_solution = holder[0]
        return z
