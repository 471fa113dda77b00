"""The READMEs' examples of replacing qpth run as printed."""

import re

import pytest

from conftest import ROOT

torch = pytest.importorskip("torch")


def first_block(path, heading):
    section = (ROOT / path).read_text().split(heading, 1)[1]
    scope = {}
    exec(compile(re.search(r"```python\n(.*?)```", section, re.S).group(1), str(path), "exec"), scope)
    return scope


def test_the_packages_readme_example_runs():
    z = first_block("python/README.md", "## Replacing qpth in a BarrierNet layer")["z"]
    assert z.shape == (20, 2) and bool((z[:, 0] <= 0.5 + 1e-12).all())


def test_the_readmes_barrier_layer_runs():
    layer = first_block("README.md", "## From Python")["barrier_layer"]
    y = torch.tensor([[2.0, 1.0], [0.0, -1.0]], dtype=torch.float64)
    z = layer(y, torch.tensor([[1.0, 0.0]], dtype=torch.float64), torch.tensor([0.5], dtype=torch.float64))
    torch.testing.assert_close(z, torch.tensor([[0.5, 1.0], [0.0, -1.0]], dtype=torch.float64))
