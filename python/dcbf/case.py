"""The case study: an ego car (kinematic bicycle, controls steering δ and acceleration a, filtered
through their rates u̇) overtaking preceding vehicles, with the dCBF safety filter between a
policy and the car. The filter, the simulator and the model files are the Rust core's, the same
code ``trainer`` runs and the page runs in wasm.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence, Union

import numpy as np

from . import _dcbf
from ._dcbf import DcbfError

__all__ = [
    "SAMPLE_COLUMNS",
    "Filter",
    "FilterResult",
    "Model",
    "Observation",
    "Simulation",
    "export_torch",
    "load_model",
    "scenarios",
]

SAMPLE_COLUMNS: tuple = tuple(_dcbf.SAMPLE_COLUMNS)
"""The columns of :meth:`Simulation.samples`, one row per audited 0.01 s sample."""


@dataclass(frozen=True)
class FilterResult:
    """What :meth:`Filter.filter` answered."""

    yhat: np.ndarray
    """The filtered rate ``u̇* = (δ̇, ȧ)``."""
    relaxed: bool
    """Whether the safety rows had to be loosened (the QP was infeasible as posed)."""
    slack: float
    """The loosening (0 when solved as posed)."""
    rows: list
    """Every QP row ``g·ŷ ≤ h`` as a dict: ``g``, ``h``, ``role`` (``{"kind": "barrier"|"bound"|
    "feasibility", ...}``), ``active``, ``loosened`` (the bound it was held to, or None)."""
    psi: list
    """Per dCBF row, the chain ``ψ0 = b, ψ1, ψ2`` at the point."""

    @property
    def b(self) -> float:
        """The smallest barrier value ``ψ0`` over the dCBF rows."""
        return min(p[0] for p in self.psi)


class Filter:
    """The deployed dCBF safety filter of the case study around preceding vehicles.

    ``obstacles``: ``(x, y, speed)`` of each vehicle at ``t = 0`` (moving along +x); ``p``: the
    chain's class-K gains ``(p1, p2)``; ``theta_p``: the dCBF gain ϑp; ``barrier``: ``"disk"`` (the
    paper's disk around the car's centre) or ``"footprint"`` (the car's four corners);
    ``feasibility``: the layer that keeps the QP feasible in the future (on by default).
    """

    def __init__(self, obstacles: Sequence[Sequence[float]], *, p=None, theta_p=None, barrier="disk", feasibility=True):
        obstacles = [tuple(float(v) for v in o) for o in obstacles]
        self._inner = _dcbf.Filter(obstacles, p=p, theta_p=theta_p, barrier=barrier, feasibility=feasibility)

    def filter(self, x, u, t, y, *, new_period=True) -> FilterResult:
        """The filtered rate for state ``x = (px, py, θ, v)``, controls ``u = (δ, a)``, time
        ``t`` and reference ``y = (δ̇, ȧ)``. ``new_period``: the call starts a control period
        (the feasibility layer chooses its backup law first), as at every 0.1 s of a sampled
        controller; pass False for further calls inside the same period."""
        x, u, y = (list(map(float, v)) for v in (x, u, y))
        if new_period:
            self._inner.begin_period(x, u, float(t))
        view, psi = self._inner.filter(x, u, float(t), y)
        view = json.loads(view)
        slack = view["slack"]
        return FilterResult(
            yhat=np.asarray(view["yhat"]),
            relaxed=slack is not None,
            slack=0.0 if slack is None else float(slack),
            rows=view["rows"],
            psi=json.loads(psi),
        )


def scenarios(count: int, seed: int = 0, *, barrier="disk", feasibility=True) -> list:
    """``count`` seeded scenario entries (dicts) drawn inside the guarantee's start set, the same
    as ``trainer scenarios --count COUNT --seed SEED`` writes; each one a :class:`Simulation`
    takes."""
    return json.loads(_dcbf.scenarios(int(count), int(seed), barrier=barrier, feasibility=feasibility))["scenarios"]


class Model:
    """A trained policy from a model folder (``model.json`` + ``model.safetensors``)."""

    def __init__(self, inner):
        self._inner = inner

    @property
    def config(self) -> dict:
        """``model.json``, parsed."""
        return json.loads(self._inner.config())

    @property
    def kind(self) -> str:
        """``"dcbf"`` or ``"node"``."""
        return self._inner.kind

    @property
    def input_dim(self) -> int:
        """Raw inputs: the LiDAR's rays, then ``δ, a, θ, v``."""
        return self._inner.input_dim

    def __call__(self, inputs) -> tuple:
        """``(y, ϑp)`` for one raw input, in float32 as the simulator and the page evaluate it."""
        y, theta = self._inner.forward(np.ascontiguousarray(inputs, dtype=np.float32))
        return np.asarray(y, dtype=np.float32), theta

    def __repr__(self):
        return f"Model(kind={self.kind!r}, layers={self.config['layers']})"


def load_model(path) -> Model:
    """Reads the model in folder ``path`` (checked as every reader checks it)."""
    return Model(_dcbf.Model.load(str(path)))


@dataclass(frozen=True)
class Observation:
    """What a Python reference sees at the start of each control period."""

    t: float
    """Time, s."""
    x: np.ndarray
    """``(px, py, θ, v)``."""
    u: np.ndarray
    """``(δ, a)``."""
    scan: np.ndarray
    """The LiDAR's distances (with the episode's noise), metres."""


Reference = Union[str, Model, Callable[[Observation], Sequence[float]]]


class Simulation:
    """One closed-loop episode of the case study (10 s, a control period of 0.1 s, audited at
    every 0.01 s sample).

    ``scenario``: a dict (or its JSON) of one scenario entry, e.g. ``{"ego": {"px": 0, "py": 0},
    "obstacle": {"x": 20, "y": 0}, "seed": 1}`` (the start must lie in the guarantee's set);
    ``reference``: ``"adversarial"``, ``"random"``, ``"zero"``, ``"saturate-left"``,
    ``"saturate-right"``, ``"expert"`` (the NMPC's control, reached by each period's end), a :class:`Model` (or a model folder's ``pathlib.Path``), or a callable ``f(Observation) -> (δ̇, ȧ)`` called
    once per period and held over it; ``controller``: ``"dcbf"`` (the reference through the
    filter), ``"node"`` (unfiltered) or ``"nmpc"`` (the expert; the reference is unused);
    ``method``: ``"dopri5"`` or ``"<rk4|rk38|abm|euler>x<steps>"`` (e.g. ``"rk4x1"``, ``"abmx10"``); ``noise``: LiDAR noise level in
    ``[0, 1]``.
    """

    def __init__(self, scenario, reference: Reference, *, controller="dcbf", method="dopri5", noise=0.0, barrier="disk", feasibility=True):
        if not isinstance(scenario, str):
            scenario = json.dumps(scenario)
        self._callable = None
        if isinstance(reference, os.PathLike):
            reference = load_model(reference)
        if isinstance(reference, Model):
            core_ref = reference._inner
        elif isinstance(reference, str):
            core_ref = reference
        elif callable(reference):
            self._callable, core_ref = reference, "held"
        else:
            raise DcbfError("reference: expected a name, a Model or a callable")
        self._inner = _dcbf.Simulation(scenario, core_ref, controller=controller, method=method, noise=float(noise), barrier=barrier, feasibility=feasibility)

    def observation(self) -> Observation:
        """The state and the LiDAR scan at the start of the coming period."""
        s = self._inner.state
        return Observation(t=self._inner.time, x=s[:4].copy(), u=s[4:].copy(), scan=self._inner.scan())

    def step(self):
        """Runs one control period (a Python reference is asked for its ``y`` first)."""
        if self._callable is not None:
            y = np.asarray(self._callable(self.observation()), dtype=np.float64).reshape(-1)
            if y.shape != (2,) or not np.all(np.isfinite(y)):
                raise DcbfError(f"the reference returned {y!r}: expected two finite numbers (δ̇, ȧ)")
            self._inner.drive([float(y[0]), float(y[1])])
        self._inner.step()

    def run(self) -> dict:
        """Runs the episode to its end; returns :meth:`metrics`."""
        if self._callable is None:
            self._inner.run()
        while not self._inner.done:
            self.step()
        return self.metrics()

    @property
    def done(self) -> bool:
        return self._inner.done

    @property
    def time(self) -> float:
        return self._inner.time

    @property
    def state(self) -> np.ndarray:
        """``(px, py, θ, v, δ, a)`` now."""
        return self._inner.state

    def samples(self) -> np.ndarray:
        """Every audited sample so far, ``(T, len(SAMPLE_COLUMNS))``."""
        return self._inner.samples()

    def column(self, name: str) -> np.ndarray:
        """One column of :meth:`samples` by name (``"b"``, ``"px"``, …)."""
        try:
            return self.samples()[:, SAMPLE_COLUMNS.index(name)]
        except ValueError:
            raise DcbfError(f"no column {name!r}: the columns are {SAMPLE_COLUMNS}") from None

    def metrics(self) -> dict:
        """The episode's metrics so far (``min_b``, ``collided``, ``relaxed_samples``,
        ``overtaken``, …), as ``trainer eval`` reports them."""
        return json.loads(self._inner.metrics())


def _layers(module):
    """The Linear layers and the hidden activation of an ``nn.Sequential`` of Linear and
    ReLU/Tanh."""
    import torch.nn as nn

    linears, acts = [], []
    expect_linear = True
    for i, layer in enumerate(module):
        if isinstance(layer, nn.Linear):
            if not expect_linear:
                raise DcbfError(f"layer {i}: two Linear layers in a row (an activation goes between them)")
            linears.append(layer)
            expect_linear = False
        elif isinstance(layer, (nn.ReLU, nn.Tanh)):
            if expect_linear:
                raise DcbfError(f"layer {i}: an activation must follow a Linear layer")
            acts.append("relu" if isinstance(layer, nn.ReLU) else "tanh")
            expect_linear = True
        elif isinstance(layer, nn.Identity):
            continue
        else:
            raise DcbfError(f"layer {i}: {type(layer).__name__} is not supported (Linear, ReLU, Tanh)")
    if not linears or expect_linear:
        raise DcbfError("the module must end with a Linear layer (the output is linear)")
    if len(set(acts)) > 1:
        raise DcbfError(f"every hidden activation must be the same, found {sorted(set(acts))}")
    return linears, (acts[0] if acts else "relu")


def export_torch(module, path, *, kind="dcbf", input_mean=None, input_std=None, output_scale=None, theta_p=2.0, theta_head=None, theta_min=0.1, gains=(2.0, 2.0), barrier=None, force=False):
    """Writes a PyTorch ``nn.Sequential`` of Linear and ReLU (or Tanh) layers as a model folder
    that ``trainer simulate``, ``trainer eval``, :func:`load_model` and the page read.

    The network sees ``(x − input_mean) / input_std`` (defaults 0 and 1) of the raw input (the
    LiDAR's rays, then ``δ, a, θ, v``) and outputs ``y = output_scale ⊙ net(·)`` (2 values).
    ``theta_p``: a fixed dCBF gain ϑp, or ``"head"`` with ``theta_head`` an ``nn.Linear(hidden, 1)``
    on the last hidden layer's activation (ϑp = ``theta_min`` + softplus(head)). ``gains``: the
    chain's class-K gains. Nothing is overwritten without ``force``; the files are written
    atomically after the same checks as every reader's.
    """
    import torch

    linears, activation = _layers(module)
    if linears[-1].out_features != 2:
        raise DcbfError(f"the output layer has {linears[-1].out_features} outputs, expected 2 (δ̇, ȧ)")
    n_in = linears[0].in_features
    widths = [n_in] + [l.out_features for l in linears]

    def values(v, default, n, name):
        a = np.full(n, default, dtype=np.float32) if v is None else np.asarray(
            v.detach().cpu().numpy() if torch.is_tensor(v) else v, dtype=np.float32
        ).reshape(-1)
        if a.shape != (n,):
            raise DcbfError(f"{name} has {a.size} entries, expected {n}")
        return [float(x) for x in a]

    config = {
        "format": "dcbf-model",
        "version": 1,
        "kind": kind,
        "layers": widths,
        "activation": activation,
        "input_mean": values(input_mean, 0.0, n_in, "input_mean"),
        "input_std": values(input_std, 1.0, n_in, "input_std"),
        "gains": {"p": [float(g) for g in gains]},
        "training": {"exported_from": "pytorch"},
    }
    if output_scale is not None:
        config["output_scale"] = values(output_scale, 1.0, 2, "output_scale")
    if barrier is not None:
        config["barrier"] = barrier
    tensors = []

    def add(name, t):
        a = np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)
        tensors.append((name, list(a.shape), a.reshape(-1)))

    for i, layer in enumerate(linears):
        add(f"l{i}.weight", layer.weight)
        if layer.bias is None:
            add(f"l{i}.bias", torch.zeros(layer.out_features))
        else:
            add(f"l{i}.bias", layer.bias)
    if isinstance(theta_p, str):
        if theta_p != "head" or theta_head is None:
            raise DcbfError("theta_p: a number, or 'head' with theta_head an nn.Linear(hidden, 1)")
        config["theta_p"] = {"mode": "head", "min": float(theta_min)}
        add("theta_head.weight", theta_head.weight)
        add("theta_head.bias", theta_head.bias if theta_head.bias is not None else torch.zeros(1))
    else:
        if theta_head is not None:
            raise DcbfError("theta_head is given but theta_p is a fixed number: pass theta_p='head'")
        if not (math.isfinite(float(theta_p)) and float(theta_p) > 0):
            raise DcbfError(f"theta_p = {theta_p}: a fixed gain must be finite and > 0")
        config["theta_p"] = {"mode": "fixed", "value": float(theta_p)}
    _dcbf.write_model(str(Path(path)), json.dumps(config), tensors, force)
    return load_model(path)
