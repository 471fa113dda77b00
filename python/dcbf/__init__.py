"""dcbf: differentiable high-order control barrier functions, from Python.

- :mod:`dcbf.qp`: the exact QP layer ``min ½(ŷ−y)ᵀdiag(w)(ŷ−y) s.t. Gŷ ≤ h``, batched, with its
  implicit backward and the same relaxation (status and slack) as the Rust core.
- :mod:`dcbf.torch`: :class:`~dcbf.torch.BarrierQP`, a ``torch.autograd.Function`` that replaces
  qpth's ``QPFunction`` on BarrierNet-sized problems (torch is imported only there).
- The case study: :class:`Filter` (the deployed dCBF safety filter), :class:`Simulation` (a
  closed-loop episode with a named reference, a model or a Python callable), :func:`load_model`
  and :func:`export_torch` (a PyTorch ``nn.Sequential`` into the model-folder format that
  ``trainer simulate``, ``trainer eval`` and the page read); :func:`scenarios` draws starts
  from the guarantee's start set.

Every error is a :class:`DcbfError` (a ``ValueError``) carrying the core's message.
"""

from ._dcbf import DcbfError, __version__
from . import qp
from .case import (
    SAMPLE_COLUMNS,
    Filter,
    FilterResult,
    Model,
    Observation,
    Simulation,
    export_torch,
    load_model,
    scenarios,
)

__all__ = [
    "DcbfError",
    "Filter",
    "FilterResult",
    "Model",
    "Observation",
    "SAMPLE_COLUMNS",
    "Simulation",
    "__version__",
    "export_torch",
    "load_model",
    "qp",
    "scenarios",
]
