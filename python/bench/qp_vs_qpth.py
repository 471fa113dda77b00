"""The QP layer from PyTorch: dcbf.torch.QPFunction against qpth's QPFunction, same problems,
same process, medians.

The problems are the case study's own (the paper's QP: one dCBF row and four control-bound
rows, two variables): the rows of the deployed filter along closed-loop episodes from sampled
starts, with references drawn around the episode's. Each answer is also compared with an exact
solve (active-set enumeration), so the table says how far each layer is from the true minimiser.

    python bench/qp_vs_qpth.py [--repeats 30] [--out results.json]
"""

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from qpth.qp import QPFunction as QpthFunction

import dcbf
from dcbf.torch import QPFunction

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from conftest import exact_qp  # noqa: E402


def case_study_problems(count, seed=0):
    """``count`` QPs of the deployed filter (dCBF + bound rows) at states of closed-loop episodes."""
    rng = np.random.default_rng(seed)
    G, h, y = [], [], []
    for entry in dcbf.scenarios(max(1, count // 50 + 1), seed=seed):
        sim = dcbf.Simulation(entry, "adversarial", method="rk4x1")
        sim.run()
        s = sim.samples()
        ox, oy = entry["obstacle"]["x"], entry["obstacle"].get("y", 0.0)
        f = dcbf.Filter([(ox, oy, entry["obstacle"]["v"])], feasibility=False)
        for row in s[:: 10][:50]:
            t, x, u = row[0], row[1:5], row[5:7]
            ref = rng.normal(size=2) * [0.5, 8.0]
            r = f.filter(x, u, t, ref)
            G.append([q["g"] for q in r.rows])
            h.append([q["h"] for q in r.rows])
            y.append(ref)
            if len(y) == count:
                return (torch.tensor(np.array(a), dtype=torch.float64) for a in (y, G, h))
    raise RuntimeError("not enough problems")


def median_ms(f, repeats):
    f()  # warm
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--batches", default="1,20,1000")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (qpth's batched solve uses them)")
    ap.add_argument("--out")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    e = torch.Tensor()
    results = []
    for b in (int(x) for x in args.batches.split(",")):
        y, G, h = case_study_problems(b)
        Q = torch.eye(2, dtype=torch.float64).expand(b, 2, 2).contiguous()
        p = -y
        exact = np.array([exact_qp(y[i].numpy(), G[i].numpy(), h[i].numpy(), np.ones(2))[0] for i in range(b)])
        row = {"batch": b}
        for name, layer in (("dcbf", QPFunction(verbose=-1)), ("qpth", QpthFunction(verbose=-1))):
            def fwd():
                with torch.no_grad():
                    return layer(Q, p, G, h, e, e)

            def fwd_bwd():
                pp = p.clone().requires_grad_()
                GG = G.clone().requires_grad_()
                hh = h.clone().requires_grad_()
                z = layer(Q, pp, GG, hh, e, e)
                z.sum().backward()
                return z

            z = fwd().numpy()
            err = np.abs(z - exact).max(axis=1)
            row[name] = {
                "forward_ms": median_ms(fwd, args.repeats),
                "forward_backward_ms": median_ms(fwd_bwd, args.repeats),
                "max_error": float(err.max()),
                "wrong_1e-6": int((err > 1e-6 * (1 + np.abs(exact).max(axis=1))).sum()),
            }
        results.append(row)
        d, q = row["dcbf"], row["qpth"]
        print(
            f"batch {b:>4}: forward dcbf {d['forward_ms']:.4f} ms, qpth {q['forward_ms']:.3f} ms "
            f"({q['forward_ms'] / d['forward_ms']:.0f}x); forward+backward dcbf {d['forward_backward_ms']:.4f} ms, "
            f"qpth {q['forward_backward_ms']:.3f} ms ({q['forward_backward_ms'] / d['forward_backward_ms']:.0f}x); "
            f"max |z - exact|: dcbf {d['max_error']:.1e} ({d['wrong_1e-6']} of {b} off by > 1e-6), "
            f"qpth {q['max_error']:.1e} ({q['wrong_1e-6']} of {b})",
            flush=True,
        )
    if args.out:
        Path(args.out).write_text(json.dumps({"threads": args.threads, "results": results}, indent=2))


if __name__ == "__main__":
    main()
