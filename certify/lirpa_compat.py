"""The one way in to auto_LiRPA 0.3 (2022) on torch 2.x / numpy 2: three patches, then import.

auto_LiRPA 0.3 declares torch<1.13 and breaks on newer stacks in three places:
1. `from numpy.lib.arraysetops import isin` — the module moved in numpy 2: we register a shim
   module exposing numpy's `isin`.
2. `torch.onnx.symbolic_helper._set_opset_version` — gone: a setter of the opset global it used
   to call, harmless for the graph parsing auto_LiRPA does.
3. `torch._C.Node.__getitem__` (node[attr]) — gone: `node.kindOf(k)` names the typed getter
   (`i`, `f`, `s`, `t`, `is`, ...), so we call that one.
With these, IBP, CROWN and CROWN-IBP bounds on MLPs run; alpha-CROWN fails an internal
assertion and is not offered. Tests check soundness (sampled outputs inside the bounds).
"""

from __future__ import annotations

import sys
import types

import numpy as np
import torch

_patched = False


def _patch() -> None:
    global _patched
    if _patched:
        return
    if "numpy.lib.arraysetops" not in sys.modules:
        try:
            import numpy.lib.arraysetops  # noqa: F401  (numpy < 2)
        except ImportError:
            shim = types.ModuleType("numpy.lib.arraysetops")
            shim.isin = np.isin
            sys.modules["numpy.lib.arraysetops"] = shim
    import torch.onnx.symbolic_helper as sh

    if not hasattr(sh, "_set_opset_version"):

        def _set_opset_version(opset_version: int) -> None:
            sh._export_onnx_opset_version = opset_version  # what the removed helper used to set

        sh._set_opset_version = _set_opset_version
    node = torch._C.Node
    if not hasattr(node, "__getitem__"):

        def _getitem(self, key):
            kind = self.kindOf(key)
            return getattr(self, "is_" if kind == "is" else kind)(key)

        node.__getitem__ = _getitem
    _patched = True


def lirpa():
    """The patched auto_LiRPA module."""
    _patch()
    import auto_LiRPA

    return auto_LiRPA


METHODS = ("IBP", "CROWN", "CROWN-IBP")


def output_bounds(
    model: torch.nn.Module, x: torch.Tensor, eps, method: str = "CROWN"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sound lower/upper bounds (B, out) of model over the ℓ∞ box x ± eps (eps scalar or (d,))."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    al = lirpa()
    model = model.eval()
    bounded = al.BoundedModule(model, torch.zeros_like(x[:1]), verbose=False)
    eps_t = torch.as_tensor(eps, dtype=x.dtype)
    ptb = al.PerturbationLpNorm(norm=np.inf, x_L=x - eps_t, x_U=x + eps_t)
    bx = al.BoundedTensor(x, ptb)
    lb, ub = bounded.compute_bounds(x=(bx,), method=method)
    return lb.detach(), ub.detach()
