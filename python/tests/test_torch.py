"""dcbf.torch: the QP layer in PyTorch, against gradcheck, qpth and an exact solve."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
qpth = pytest.importorskip("qpth.qp")

import dcbf  # noqa: E402
from dcbf.torch import QPFunction, barrier_qp  # noqa: E402
from conftest import exact_qp  # noqa: E402

E = torch.Tensor()  # qpth's idiom for "no equality rows"


def barriernet_batch(seed, batch=20, n=2, m=4, dtype=torch.float64):
    """A BarrierNet-sized batch: identity-like diagonal Q, rows that hold at a random point."""
    g = torch.Generator().manual_seed(seed)
    q = torch.rand(batch, n, generator=g, dtype=dtype) * 2 + 0.5
    p = torch.randn(batch, n, generator=g, dtype=dtype) * 3
    G = torch.randn(batch, m, n, generator=g, dtype=dtype)
    inside = torch.randn(batch, n, generator=g, dtype=dtype)
    h = (G @ inside.unsqueeze(-1)).squeeze(-1) + torch.rand(batch, m, generator=g, dtype=dtype) + 0.1
    return q, p, G, h


def test_gradcheck_in_float64():
    checked = 0
    for seed in range(40):
        q, p, G, h = barriernet_batch(seed, batch=1, m=3)
        sol = dcbf.qp.solve(-(p / q).numpy(), G.numpy(), h.numpy(), weights=q.numpy())
        margin = np.where(sol.active, sol.lam, h.numpy() - np.einsum("brn,bn->br", G.numpy(), sol.yhat))
        if margin.min() < 1e-3 or not sol.active.any():
            continue  # near a change of active set, or nothing active: not a useful check
        args = tuple(a[0].clone().requires_grad_() for a in (q, p, G, h))
        f = lambda q, p, G, h: barrier_qp(torch.diag_embed(q), p, G, h)
        assert torch.autograd.gradcheck(f, args, eps=1e-6, atol=1e-6, rtol=1e-5)
        checked += 1
    assert checked >= 10


def test_full_q_gradient_matches_optnet_and_gradcheck_on_the_diagonal():
    q, p, G, h = barriernet_batch(3, batch=5)
    Q = torch.diag_embed(q).requires_grad_()
    z = QPFunction()(Q, p, G, h, E, E)
    z.sum().backward()
    # The diagonal through Q equals the gradient through q of Q = diag(q).
    q2 = q.clone().requires_grad_()
    barrier_qp(torch.diag_embed(q2), p, G, h).sum().backward()
    torch.testing.assert_close(torch.diagonal(Q.grad, dim1=-2, dim2=-1), q2.grad)
    # Symmetric, as OptNet's ½(d_z zᵀ + z d_zᵀ).
    torch.testing.assert_close(Q.grad, Q.grad.transpose(-1, -2))


def test_agrees_with_qpth_on_barriernet_sized_problems():
    for seed in range(5):
        q, p, G, h = barriernet_batch(seed)
        ours_args = [a.clone().requires_grad_() for a in (p, G, h)]
        theirs_args = [a.clone().requires_grad_() for a in (p, G, h)]
        Q = torch.diag_embed(q)
        ours = QPFunction(verbose=-1)(Q, *ours_args[:2], ours_args[2], E, E)
        theirs = qpth.QPFunction(verbose=-1)(Q, *theirs_args[:2], theirs_args[2], E, E)
        torch.testing.assert_close(ours, theirs, atol=1e-4, rtol=1e-4)
        w = torch.randn(ours.shape, dtype=ours.dtype, generator=torch.Generator().manual_seed(seed))
        (ours * w).sum().backward()
        (theirs * w).sum().backward()
        for a, b in zip(ours_args, theirs_args):
            torch.testing.assert_close(a.grad, b.grad, atol=2e-3, rtol=2e-3)


def test_exact_where_the_rows_are_badly_scaled():
    # A barrier row of norm 1e5 beside unit bound rows: the answer is the exact minimiser.
    q = torch.ones(2, dtype=torch.float64)
    p = torch.tensor([-3.0, 2.0], dtype=torch.float64)
    G = torch.tensor([[4e5, 1e5], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    h = torch.tensor([2e5, 2.0, 2.0, 0.3], dtype=torch.float64)
    z = QPFunction()(torch.diag(q), p, G, h, E, E)
    exact, _ = exact_qp(-p.numpy(), G.numpy(), h.numpy(), q.numpy())
    np.testing.assert_allclose(z[0].numpy(), exact, atol=1e-9)


def test_shapes_dtypes_and_the_solution_are_as_qpth_gives_them():
    q, p, G, h = barriernet_batch(0, batch=1)
    f = QPFunction(verbose=-1, eps=1e-12, maxIter=20)
    z = f(torch.diag(q[0]), p[0], G[0], h[0], E, E)  # nothing batched: (1, n) as qpth
    assert z.shape == (1, 2) and z.dtype == torch.float64
    z32 = f(torch.diag(q[0]).float(), p[0].float(), G[0].float(), h[0].float(), E, E)
    assert z32.dtype == torch.float32
    torch.testing.assert_close(z32.double(), z, atol=1e-5, rtol=1e-5)
    assert f.last_solution.yhat.shape == (1, 2) and not f.last_solution.relaxed[0]
    # A shared Q, G, h with a batch of references.
    zb = f(torch.eye(2, dtype=torch.float64), torch.randn(7, 2, dtype=torch.float64), G[0], h[0], E, E)
    assert zb.shape == (7, 2)


def test_infeasible_rows_are_relaxed_and_reported():
    G = torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    h = torch.tensor([-1.0, -1.0, 0.5], dtype=torch.float64)
    f = QPFunction(hard=[False, False, True])
    z = f(torch.eye(2, dtype=torch.float64), torch.zeros(2, dtype=torch.float64), G, h, E, E)
    assert bool(f.last_solution.relaxed[0]) and f.last_solution.slack[0] == pytest.approx(1.0)
    assert torch.isfinite(z).all()


def test_bad_input_raises():
    q, p, G, h = barriernet_batch(0, batch=1)
    full = torch.tensor([[1.0, 0.1], [0.1, 1.0]], dtype=torch.float64)
    with pytest.raises(dcbf.DcbfError, match="diagonal"):
        QPFunction()(full, p[0], G[0], h[0], E, E)
    with pytest.raises(dcbf.DcbfError, match="equality"):
        QPFunction()(torch.eye(2, dtype=torch.float64), p[0], G[0], h[0], torch.ones(1, 2), torch.ones(1))
    with pytest.raises(dcbf.DcbfError, match="not finite"):
        QPFunction()(torch.eye(2, dtype=torch.float64), p[0] * np.nan, G[0], h[0], E, E)


def test_a_barriernet_layer_trains_through_the_qp():
    # A tiny BarrierNet: a network proposes p (the reference), the QP keeps ŷ₀ ≤ 0.5; trained
    # to a target inside the set, the loss falls and ŷ stays feasible.
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 16), torch.nn.Tanh(), torch.nn.Linear(16, 2)).double()
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    x = torch.randn(64, 3, dtype=torch.float64)
    target = torch.stack([x[:, 0].clamp(max=0.4), x[:, 1]], 1)
    G = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    h = torch.tensor([0.5], dtype=torch.float64)
    layer = QPFunction(verbose=-1)
    losses = []
    for _ in range(60):
        z = layer(torch.eye(2, dtype=torch.float64), -net(x), G, h, E, E)
        loss = ((z - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0]
    assert (z[:, 0] <= 0.5 + 1e-9).all()
