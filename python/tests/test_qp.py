"""dcbf.qp: the QP layer from numpy, against an independent exact solve and finite differences."""

import numpy as np
import pytest

import dcbf
from conftest import exact_qp, random_problem


def test_solve_matches_an_active_set_enumeration():
    rng = np.random.default_rng(0)
    for _ in range(200):
        n, r = rng.integers(1, 4), rng.integers(1, 6)
        y, G, h, w = random_problem(rng, n, r)
        s = dcbf.qp.solve(y, G, h, weights=w)
        z, lam = exact_qp(y, G, h, w)
        assert not s.relaxed and s.slack == 0.0
        np.testing.assert_allclose(s.yhat, z, atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(s.lam, lam, atol=1e-8, rtol=1e-7)
        # KKT: stationarity with the returned multipliers.
        np.testing.assert_allclose(w * (s.yhat - y) + G.T @ s.lam, 0.0, atol=1e-9)


def test_badly_scaled_rows_are_solved_exactly():
    # Rows of norm 1e6 and 1e-6 (a barrier row of a fast car next to a bound row): normalised
    # inside, so the answer is the exact one.
    y = np.array([3.0, -2.0])
    G = np.array([[2e6, 1e6], [0.0, -3e-6], [1.0, 0.0]])
    h = np.array([1e6, 3e-6, 0.4])
    s = dcbf.qp.solve(y, G, h)
    z, _ = exact_qp(y, G, h, np.ones(2))
    np.testing.assert_allclose(s.yhat, z, atol=1e-10)


def test_a_batch_is_each_problem_solved_alone_and_broadcasts():
    rng = np.random.default_rng(1)
    probs = [random_problem(rng, 2, 5) for _ in range(300)]  # 300 > the parallel threshold
    y, G, h, w = (np.stack(a) for a in zip(*probs))
    batch = dcbf.qp.solve(y, G, h, weights=w)
    assert batch.yhat.shape == (300, 2) and batch.lam.shape == (300, 5)
    for i in (0, 17, 299):
        one = dcbf.qp.solve(y[i], G[i], h[i], weights=w[i])
        assert np.array_equal(one.yhat, batch.yhat[i]) and np.array_equal(one.active, batch.active[i])
    # One G and h for every reference of the batch.
    shared = dcbf.qp.solve(y, G[0], h[0])
    for i in (0, 5):
        np.testing.assert_array_equal(shared.yhat[i], dcbf.qp.solve(y[i], G[0], h[0]).yhat)


def test_infeasible_rows_are_relaxed_by_the_smallest_common_slack():
    # ŷ₀ ≥ 1 and ŷ₀ ≤ −1: both loosened by s* = 1 meet at 0; the hard bound row stays.
    G = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    h = np.array([-1.0, -1.0, 0.5])
    s = dcbf.qp.solve([0.3, 2.0], G, h, hard=[False, False, True])
    assert s.relaxed
    assert s.slack == pytest.approx(1.0, abs=1e-9)
    assert s.yhat[0] == pytest.approx(0.0, abs=1e-5) and s.yhat[1] == pytest.approx(0.5, abs=1e-12)
    with pytest.raises(dcbf.DcbfError):
        dcbf.qp.solve([0.3, 2.0], G, h, hard=[True, True, True])


def _loss_grads_by_fd(y, G, h, w, c, eps=1e-6):
    def loss(y, G, h, w):
        return c @ dcbf.qp.solve(y, G, h, weights=w).yhat

    out = []
    for a in (y, G, h, w):
        g = np.zeros_like(a)
        for idx in np.ndindex(a.shape):
            args = [y.copy(), G.copy(), h.copy(), w.copy()]
            k = [id(x) for x in (y, G, h, w)].index(id(a))
            args[k][idx] += eps
            up = loss(*args)
            args[k][idx] -= 2 * eps
            down = loss(*args)
            g[idx] = (up - down) / (2 * eps)
        out.append(g)
    return out


def test_backward_matches_finite_differences():
    rng = np.random.default_rng(2)
    checked = 0
    while checked < 40:
        y, G, h, w = random_problem(rng, 2, 4)
        s = dcbf.qp.solve(y, G, h, weights=w)
        # Skip problems near a change of active set, where the loss is not differentiable.
        margin = np.where(s.active, s.lam, h - G @ s.yhat)
        if margin.min() < 1e-3:
            continue
        c = rng.normal(size=2)
        grads = dcbf.qp.backward(y, G, h, c, weights=w, solution=s)
        for got, want in zip(grads, _loss_grads_by_fd(y, G, h, w, c)):
            np.testing.assert_allclose(got, want, atol=1e-5, rtol=1e-5)
        checked += 1


def test_backward_of_a_relaxed_solve_matches_finite_differences():
    # ŷ₀ ≥ 1 + 0.2 ŷ₁ and ŷ₀ ≤ −1 − 0.5 ŷ₁ cannot both hold with |ŷ₁| ≤ 0.5 (hard rows).
    G = np.array([[-1.0, 0.2], [1.0, 0.5], [0.0, 1.0], [0.0, -1.0]])
    h = np.array([-1.0, -1.0, 0.5, 0.5])
    y, w = np.array([0.3, -2.0]), np.array([1.0, 2.0])
    kinds = np.array([False, False, True, True])
    s = dcbf.qp.solve(y, G, h, weights=w, hard=kinds)
    assert s.relaxed
    c = np.array([0.7, -1.3])
    got = dcbf.qp.backward(y, G, h, c, weights=w, hard=kinds, solution=s)

    def loss(y, G, h, w):
        return c @ dcbf.qp.solve(y, G, h, weights=w, hard=kinds).yhat

    eps = 1e-6
    for k, a in enumerate((y, G, h, w)):
        for idx in np.ndindex(a.shape):
            args = [y.copy(), G.copy(), h.copy(), w.copy()]
            args[k][idx] += eps
            up = loss(*args)
            args[k][idx] -= 2 * eps
            fd = (up - loss(*args)) / (2 * eps)
            assert got[k][idx] == pytest.approx(fd, abs=1e-4), (k, idx)


@pytest.mark.parametrize(
    "args, message",
    [
        (([np.nan, 1.0], [[1.0, 0.0]], [0.5]), "not finite"),
        (([1.0, 1.0], [[1.0, 0.0, 0.0]], [0.5]), "shape"),
        (([1.0, 1.0], [[1.0, 0.0]], [0.5, 1.0]), "shape"),
        ((np.zeros((3, 2)), np.zeros((4, 1, 2)), [0.5]), "batch"),
    ],
)
def test_bad_input_is_a_clear_error(args, message):
    with pytest.raises(dcbf.DcbfError, match=message):
        dcbf.qp.solve(*args)
    with pytest.raises(ValueError):  # DcbfError is a ValueError
        dcbf.qp.solve(*args)


def test_a_non_positive_weight_names_its_problem_in_the_batch():
    with pytest.raises(dcbf.DcbfError, match="problem 1 of the batch"):
        dcbf.qp.solve(np.zeros((2, 2)), [[1.0, 0.0]], [0.5], weights=[[1.0, 1.0], [1.0, 0.0]])


def test_a_batch_is_solved_with_the_gil_released():
    # Another Python thread keeps running while a long batch is solved: the longest pause between
    # its iterations is a small part of the solve (holding the GIL, it would be all of it).
    import threading
    import time

    rng = np.random.default_rng(4)
    b = 200_000
    y = rng.normal(size=(b, 2))
    G = np.ascontiguousarray(np.broadcast_to(rng.normal(size=(5, 2)), (b, 5, 2)))
    h = np.ones((b, 5))
    w = np.ones((b, 2))
    hard = np.zeros((b, 5), dtype=bool)
    took = []

    def solve():
        t0 = time.perf_counter()
        dcbf._dcbf.qp_solve(y, G, h, w, hard)
        took.append(time.perf_counter() - t0)

    worker = threading.Thread(target=solve)
    last, longest = time.perf_counter(), 0.0
    worker.start()
    while worker.is_alive():
        now = time.perf_counter()
        longest, last = max(longest, now - last), now
    worker.join()
    assert took and longest < 0.5 * took[0], (longest, took)
