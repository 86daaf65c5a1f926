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

The three patches are applied once, when this module is imported (the one place a process-wide
change happens; importing it is the documented way to ask for it): a registered shim module
`numpy.lib.arraysetops` (only where numpy 2 lacks it), the setter `_set_opset_version` on
`torch.onnx.symbolic_helper` (only where missing), and `torch._C.Node.__getitem__` (only where
missing). Each adds what is absent and replaces nothing.
"""

from __future__ import annotations

import sys
import types
import warnings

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
            # kindOf names the getter ("i", "is", "f", ...); the names ending in "_" are setters
            return getattr(self, self.kindOf(key))(key)

        node.__getitem__ = _getitem
    _patched = True


def lirpa():
    """The patched auto_LiRPA module."""
    _patch()
    # Its import calls warnings.simplefilter("once") (a process-wide change, undone here by
    # catch_warnings) and its activations' @torch.jit.script warns of a deprecation that is
    # noise for a user; other warnings of the import are passed on.
    with warnings.catch_warnings(record=True) as seen:
        import auto_LiRPA
    for w in seen:
        if "torch.jit.script" not in str(w.message):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return auto_LiRPA


_patch()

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


# -- bounds that hold for the network as it is evaluated (float32), not only in exact arithmetic ----

U32 = 2.0**-24  # unit roundoff of float32


def _gamma(n: int, u: float = U32) -> float:
    return n * u / (1.0 - n * u)


def plain_layers(model: torch.nn.Module) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W, b) of a Sequential of Linear and ReLU layers (alternating, Linear last), in float64."""
    mods = list(model.children()) if isinstance(model, torch.nn.Sequential) else []
    lin = [m for m in mods if isinstance(m, torch.nn.Linear)]
    kinds = [type(m) for m in mods]
    expected = [torch.nn.Linear if i % 2 == 0 else torch.nn.ReLU for i in range(2 * len(lin) - 1)]
    if not lin or kinds != expected:
        raise ValueError("sound_output_bounds takes a Sequential of Linear/ReLU layers ending in Linear")
    return [(m.weight.detach().double().numpy(), m.bias.detach().double().numpy()) for m in lin]


def float32_error_bound(layers: list[tuple[np.ndarray, np.ndarray]], lo: np.ndarray, hi: np.ndarray,
                        err0: np.ndarray | None = None, unit: float = U32) -> np.ndarray:  # fmt: skip
    """A bound on |f_float32(x) - f(x)| for every x in [lo, hi] (rows: boxes), f the exact network.

    Standard forward error analysis of a dot product (any summation order): fl(Wx + b) differs
    from Wx + b by at most γ_{n+1}(|W||x| + |b|), n the fan-in; with an input error e it becomes
    |W|e + γ_{n+1}(|W|(|x| + e) + |b|); ReLU adds none. |x| is bounded by interval arithmetic over
    the box (float64). `err0` (B, in): a bound on the error already in the input (e.g. its own
    float32 rounding); [lo, hi] then bounds the exact input. `unit`: the unit roundoff of the
    evaluation (2^-24 for float32; 2^-53 for a float64 evaluation). Returns (B, out)."""
    err = np.zeros_like(lo) if err0 is None else np.asarray(err0, dtype=np.float64)
    l, u = lo, hi
    for i, (w, b) in enumerate(layers):
        mag = np.maximum(np.abs(l), np.abs(u))
        aw = np.abs(w)
        err = err @ aw.T + _gamma(w.shape[1] + 1, unit) * ((mag + err) @ aw.T + np.abs(b))
        wp, wn = np.maximum(w, 0), np.minimum(w, 0)
        l, u = l @ wp.T + u @ wn.T + b, u @ wp.T + l @ wn.T + b
        if i < len(layers) - 1:
            l, u = np.maximum(l, 0), np.maximum(u, 0)
    return err


def sound_output_bounds(model: torch.nn.Module, x: torch.Tensor, eps, method: str = "CROWN") -> tuple[torch.Tensor, torch.Tensor]:
    """Bounds (B, out) that contain the float32 network's outputs at every point x + d, |d| <= eps,
    as computed in float32 (the box is widened by the rounding of that addition).

    auto_LiRPA runs on a float64 copy of the model (so its own rounding is ~2^-53 relative), and
    the bounds are widened by `float32_error_bound`, the worst rounding of a float32 forward
    pass; that margin is itself at least 2^29 times the float64 rounding of the bound
    computation, which it therefore also covers. For Sequential Linear/ReLU models."""
    import copy

    layers = plain_layers(model)
    m64 = copy.deepcopy(model).double().eval()
    x64 = x.detach().double()
    # a point x + d computed in float32 (|d| <= eps) may round half an ulp past x + eps: widen
    e64 = torch.as_tensor(eps, dtype=torch.float64)
    e64 = e64 + 2.0 * U32 * (x64.abs() + e64)
    lb, ub = output_bounds(m64, x64, e64, method=method)
    lo, hi = (x64 - e64).numpy(), (x64 + e64).numpy()
    margin = torch.as_tensor(2.0 * float32_error_bound(layers, lo, hi))
    return lb - margin, ub + margin
