"""The case study from Python: filter, simulation, model files, against the core's guarantee."""

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import dcbf
from conftest import ROOT

SHIPPED = ROOT / "www" / "models"


def test_the_guarantee_holds_from_sampled_starts_under_hostile_references():
    # Starts drawn inside the start set; references with full authority toward the vehicle, full
    # steering to a side, and seeded noise: b ≥ 0 at every 0.01 s sample, no relaxed QP.
    for entry in dcbf.scenarios(4, seed=5):
        for reference in ("adversarial", "saturate-left", "saturate-right", "random"):
            sim = dcbf.Simulation(entry, reference, method="rk4x10")
            m = sim.run()
            assert m["min_b"] >= -1e-3, (entry, reference, m)
            assert m["relaxed_samples"] == 0 and not m["collided"], (entry, reference)
            assert sim.samples().shape == (1001, len(dcbf.SAMPLE_COLUMNS))


def test_without_the_filter_the_adversarial_reference_collides():
    entry = dcbf.scenarios(1, seed=5)[0]
    m = dcbf.Simulation(entry, "adversarial", controller="node", method="rk4x10").run()
    assert m["min_b"] < 0 and m["collided"]


def test_a_python_reference_is_held_over_each_period():
    entry = dcbf.scenarios(1, seed=2)[0]
    seen = []

    def policy(obs):
        seen.append(obs)
        return (0.0, 0.0)

    by_callable = dcbf.Simulation(entry, policy)
    by_callable.run()
    by_name = dcbf.Simulation(entry, "zero")
    by_name.run()
    assert np.array_equal(by_callable.samples(), by_name.samples())
    assert len(seen) == 100 and seen[0].t == 0.0 and seen[1].t == pytest.approx(0.1)
    assert seen[0].scan.shape == (100,) and seen[0].x.shape == (4,)


def test_a_python_reference_that_pushes_into_the_vehicle_is_filtered():
    entry = dcbf.scenarios(1, seed=3)[0]

    def push(obs):
        return (0.0, 8.0)  # flat out, straight ahead

    filtered = dcbf.Simulation(entry, push).run()
    assert filtered["min_b"] >= -1e-3 and filtered["relaxed_samples"] == 0


@pytest.mark.parametrize("bad", [(np.nan, 0.0), (1.0,), "x"])
def test_a_python_reference_returning_nonsense_is_an_error(bad):
    sim = dcbf.Simulation(dcbf.scenarios(1, seed=0)[0], lambda obs: bad)
    with pytest.raises((dcbf.DcbfError, ValueError)):
        sim.step()


def test_the_shipped_model_drives_deterministically_with_noise():
    model = dcbf.load_model(SHIPPED / "dcbf")
    assert model.kind == "dcbf" and model.input_dim == 104
    entry = dcbf.scenarios(1, seed=11)[0]
    a = dcbf.Simulation(entry, model, noise=0.4)
    ma = a.run()
    b = dcbf.Simulation(entry, SHIPPED / "dcbf", noise=0.4)  # a model folder's path does too
    b.run()
    assert np.array_equal(a.samples(), b.samples())
    assert ma["min_b"] >= -1e-3 and ma["relaxed_samples"] == 0


def test_the_filter_answers_as_the_simulation_audits():
    entry = {"ego": {"px": -30.0, "py": 0.0}, "obstacle": {"x": 0.0, "y": 0.0, "v": 11.5}, "seed": 1}
    sim = dcbf.Simulation(entry, "zero")
    b0 = sim.column("b")[0]
    x, u = sim.state[:4], sim.state[4:]
    # The paper's QP (dCBF and bound rows only) lets a calm reference through unchanged.
    paper = dcbf.Filter([(0.0, 0.0, 11.5)], feasibility=False)
    calm = paper.filter(x, u, 0.0, [0.0, 0.0])
    assert calm.b == pytest.approx(b0, rel=1e-12)
    assert not calm.relaxed and np.array_equal(calm.yhat, [0.0, 0.0])
    assert [r["role"]["kind"] for r in calm.rows] == ["barrier"] + ["bound"] * 4
    # The deployed filter adds the feasibility layer's rows.
    f = dcbf.Filter([(0.0, 0.0, 11.5)])
    assert "feasibility" in [r["role"]["kind"] for r in f.filter(x, u, 0.0, [0.0, 0.0]).rows]
    # Flat out at the vehicle: the filter cuts the acceleration.
    push = f.filter(x, u, 0.0, [0.0, 50.0])
    assert push.yhat[1] < 50.0
    row = push.rows[0]
    assert np.dot(row["g"], push.yhat) <= row["h"] + 1e-9


def test_the_filter_rejects_bad_input():
    with pytest.raises(dcbf.DcbfError):
        dcbf.Filter([])
    with pytest.raises(dcbf.DcbfError, match="barrier"):
        dcbf.Filter([(0.0, 0.0, 10.0)], barrier="sphere")
    f = dcbf.Filter([(0.0, 0.0, 10.0)])
    with pytest.raises(dcbf.DcbfError):
        f.filter([np.nan, 0.0, 0.0, 10.0], [0.0, 0.0], 0.0, [0.0, 0.0])
    with pytest.raises(dcbf.DcbfError):
        f.filter([-30.0, 0.0, 0.0, 10.0], [0.0, 0.0], 0.0, [0.0])


def test_bad_scenarios_and_references_are_errors_that_say_why():
    with pytest.raises(dcbf.DcbfError, match="unsafe start"):
        dcbf.Simulation({"ego": {"px": 0.0, "py": 0.0}, "obstacle": {"x": 20.0, "y": 0.0}}, "zero")
    with pytest.raises(dcbf.DcbfError, match="unknown field"):
        dcbf.Simulation({"ego": {"px": -30.0, "py": 0.0, "speed": 3}}, "zero")
    with pytest.raises(dcbf.DcbfError, match="reference 'fast'"):
        dcbf.Simulation(dcbf.scenarios(1)[0], "fast")
    with pytest.raises(dcbf.DcbfError, match="noise"):
        dcbf.Simulation(dcbf.scenarios(1)[0], "zero", noise=2.0)
    sim = dcbf.Simulation(dcbf.scenarios(1)[0], "zero")
    sim.run()
    with pytest.raises(dcbf.DcbfError, match="over"):
        sim.step()
    with pytest.raises(dcbf.DcbfError):
        dcbf.load_model(ROOT / "no-such-model")


torch = pytest.importorskip("torch")


def torch_policy(seed, activation=torch.nn.ReLU):
    torch.manual_seed(seed)
    net = torch.nn.Sequential(
        torch.nn.Linear(104, 32), activation(), torch.nn.Linear(32, 16), activation(), torch.nn.Linear(16, 2)
    )
    head = torch.nn.Linear(16, 1)
    return net, head


def test_an_exported_torch_network_computes_what_torch_computes(tmp_path):
    net, head = torch_policy(0)
    mean = torch.rand(104) * 10
    std = torch.rand(104) + 0.5
    scale = torch.tensor([0.1, 1.5])
    model = dcbf.export_torch(net, tmp_path / "m", input_mean=mean, input_std=std, output_scale=scale, theta_p="head", theta_head=head, theta_min=0.1)
    assert model.config["layers"] == [104, 32, 16, 2]
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform(0, 30, size=104).astype(np.float32)
        y, theta = model(x)
        with torch.no_grad():
            xn = (torch.from_numpy(x) - mean) / std
            hidden = net[:-1](xn)
            want = net[-1](hidden) * scale
            want_theta = 0.1 + torch.nn.functional.softplus(head(hidden))
        np.testing.assert_allclose(y, want.numpy(), rtol=1e-5, atol=1e-5)
        assert theta == pytest.approx(want_theta.item(), rel=1e-5)


def test_an_exported_network_drives_the_simulation_and_the_trainer(tmp_path):
    net, _ = torch_policy(1, torch.nn.Tanh)
    path = tmp_path / "tanh"
    model = dcbf.export_torch(net, path, input_mean=np.full(104, 15.0), input_std=np.full(104, 10.0), theta_p=3.0)
    assert model.config["activation"] == "tanh" and model.config["theta_p"] == {"mode": "fixed", "value": 3.0}
    entry = dcbf.scenarios(1, seed=4)[0]
    m = dcbf.Simulation(entry, model, noise=0.4).run()
    assert m["min_b"] >= -1e-3 and m["relaxed_samples"] == 0
    trainer = os.environ.get("DCBF_TRAINER") or next(
        (str(p) for p in (ROOT / "target" / "release" / "trainer", ROOT / "target" / "debug" / "trainer") if p.exists()), None
    )
    if trainer is None:
        pytest.skip("no trainer binary (set DCBF_TRAINER or build dcbf-trainer)")
    scen = tmp_path / "s.json"
    subprocess.run([trainer, "scenarios", "--count", "2", "--seed", "4", "--out", str(scen)], check=True, capture_output=True)
    out = subprocess.run(
        [trainer, "simulate", "--scenarios", str(scen), "--controller", "dcbf", "--reference", f"model:{path}", "--out", str(tmp_path / "run")],
        capture_output=True, text=True,
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "run" / "episodes" / "dcbf" / "0000.csv").exists()


def test_export_keeps_what_exists_and_refuses_what_no_reader_takes(tmp_path):
    net, _ = torch_policy(2)
    path = tmp_path / "m"
    dcbf.export_torch(net, path)
    before = (path / "model.safetensors").read_bytes()
    other, _ = torch_policy(3)
    with pytest.raises(dcbf.DcbfError, match="force"):
        dcbf.export_torch(other, path)
    assert (path / "model.safetensors").read_bytes() == before
    dcbf.export_torch(other, path, force=True)
    assert (path / "model.safetensors").read_bytes() != before
    assert not list(path.glob(".*.tmp"))
    with pytest.raises(dcbf.DcbfError, match="not supported"):
        dcbf.export_torch(torch.nn.Sequential(torch.nn.Linear(104, 4), torch.nn.Sigmoid(), torch.nn.Linear(4, 2)), tmp_path / "x")
    with pytest.raises(dcbf.DcbfError, match="outputs"):
        dcbf.export_torch(torch.nn.Sequential(torch.nn.Linear(104, 3)), tmp_path / "y")
    broken = torch.nn.Sequential(torch.nn.Linear(104, 2))
    with torch.no_grad():
        broken[0].weight[0, 0] = float("nan")
    with pytest.raises(dcbf.DcbfError, match="finite"):
        dcbf.export_torch(broken, tmp_path / "z")
    assert not (tmp_path / "z").exists() or not any((tmp_path / "z").iterdir())
