"""The value network, written once in torch and mirrored exactly in CasADi with its weights as one parameter vector.

The MPC needs the critic ``V(s)`` inside its optimisation problem, and the critic changes after every training step.
So the CasADi copy takes the weights ``theta`` as an *input* of the function (the approach that do-mpc and l4casadi
recommend for small MLPs): loading new weights only changes a parameter value, nothing is rebuilt.

Both copies are built from one :class:`ValueSpec`:

* ``s_scaled = s / input_scale`` (a fixed per-input normalisation, a buffer in torch, a constant in CasADi);
* hidden layers ``h = act(W h + b)`` with a smooth activation (``tanh`` or ``softplus``; never ReLU, the SQP needs
  derivatives);
* the output ``z = W h + b`` (one unit), then ``V = -output_scale * softplus(z)`` ("nonpositive", for tasks whose
  rewards are all <= 0, so that the value cannot promise more than zero where it extrapolates) or
  ``V = output_scale * z`` ("linear").

Parameter order (:func:`flat_parameters`): layer by layer from the input, each layer's weight matrix ``(out, in)``
flattened row-major (torch's order) followed by its bias ``(out,)``. That is the order of ``net.parameters()``, so
``torch.nn.utils.parameters_to_vector`` gives the same vector.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
import torch
from torch import nn

ACTIVATIONS: tuple[str, ...] = ("tanh", "softplus")
OUTPUTS: tuple[str, ...] = ("nonpositive", "linear")
BLAS_BACKENDS: tuple[str, ...] = ("reference", "classic", "blasfeo")
"""CasADi's kernels for dense numeric matrix products (``ca.mtimes(x, y, blas)``): ``reference`` is its triple loop,
``classic`` the BLAS it was built with (OpenBLAS in the PyPI wheels), ``blasfeo`` BLASFEO."""


@dataclass(frozen=True)
class ValueSpec:
    """Architecture of the value MLP, from which both the torch net and its CasADi mirror are built."""

    n_in: int
    """Number of inputs (the prediction model's ``n_value``)."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer widths; ``()`` gives an affine value."""
    activation: str = "tanh"
    """Hidden activation, one of ``ACTIVATIONS`` (smooth ones only: the SQP differentiates the value)."""
    output: str = "nonpositive"
    """``"nonpositive"``: ``V = -output_scale * softplus(z)`` (all rewards <= 0); ``"linear"``: ``V = output_scale * z``."""
    input_scale: tuple[float, ...] | None = None
    """Fixed per-input scale: the net reads ``s / input_scale``. ``None`` means ones."""
    output_scale: float = 1.0
    """Fixed factor on the output (the value's typical magnitude), so that the net's raw output stays of order 1."""

    def __post_init__(self) -> None:
        if not (isinstance(self.n_in, (int, np.integer)) and self.n_in >= 1):
            raise ValueError(f"ValueSpec.n_in={self.n_in!r} must be an int >= 1.")
        arch = tuple(self.net_arch)
        if any(not isinstance(w, (int, np.integer)) or w < 1 for w in arch):
            raise ValueError(f"ValueSpec.net_arch={self.net_arch!r} must be a sequence of ints >= 1.")
        object.__setattr__(self, "net_arch", tuple(int(w) for w in arch))
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"ValueSpec.activation={self.activation!r} is not allowed; allowed: {ACTIVATIONS}.")
        if self.output not in OUTPUTS:
            raise ValueError(f"ValueSpec.output={self.output!r} is not allowed; allowed: {OUTPUTS}.")
        if self.input_scale is not None:
            scale = tuple(float(s) for s in self.input_scale)
            if len(scale) != self.n_in or not all(np.isfinite(s) and s > 0 for s in scale):
                raise ValueError(
                    f"ValueSpec.input_scale={self.input_scale!r} must hold n_in={self.n_in} finite positive numbers."
                )
            object.__setattr__(self, "input_scale", scale)
        if not (np.isfinite(self.output_scale) and self.output_scale > 0):
            raise ValueError(f"ValueSpec.output_scale={self.output_scale!r} must be finite and > 0.")

    @property
    def scale(self) -> np.ndarray:
        """The input scale as an array ``(n_in,)``."""
        return np.ones(self.n_in) if self.input_scale is None else np.asarray(self.input_scale, dtype=float)

    @property
    def layer_sizes(self) -> list[tuple[int, int]]:
        """``(in, out)`` of every affine layer, the output layer included."""
        widths = [self.n_in, *self.net_arch, 1]
        return list(zip(widths[:-1], widths[1:], strict=True))

    @property
    def n_params(self) -> int:
        """Length of the flat parameter vector."""
        return sum(i * o + o for i, o in self.layer_sizes)


class ValueNet(nn.Module):
    """The critic ``V(s)``: an MLP over the value input, mirrored by :func:`casadi_value`.

    :param spec: the architecture (see :class:`ValueSpec`)
    """

    def __init__(self, spec: ValueSpec) -> None:
        super().__init__()
        self.spec = spec
        layers: list[nn.Module] = []
        for i, (n_in, n_out) in enumerate(spec.layer_sizes):
            layers.append(nn.Linear(n_in, n_out))
            if i < len(spec.layer_sizes) - 1:
                layers.append(nn.Tanh() if spec.activation == "tanh" else nn.Softplus())
        self.mlp = nn.Sequential(*layers)
        # A buffer: saved with the state dict and moved with .to(), but not a trained parameter.
        self.register_buffer("input_scale", torch.as_tensor(spec.scale, dtype=torch.float32))

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """Value ``(...,)`` of inputs ``(..., n_in)``."""
        z = self.mlp(s / self.input_scale).squeeze(-1)
        if self.spec.output == "nonpositive":
            return -self.spec.output_scale * nn.functional.softplus(z)
        return self.spec.output_scale * z


def flat_parameters(net: nn.Module) -> np.ndarray:
    """The net's parameters as one float64 vector ``(n_params,)``, in the order documented in this module."""
    return torch.nn.utils.parameters_to_vector([p.detach() for p in net.parameters()]).to(torch.float64).cpu().numpy()


def load_flat_parameters(net: nn.Module, theta: np.ndarray | Sequence[float]) -> None:
    """Write a flat vector (as from :func:`flat_parameters`) into the net's parameters, in place."""
    params = list(net.parameters())
    theta = np.asarray(theta, dtype=np.float64)
    n = sum(p.numel() for p in params)
    if theta.shape != (n,):
        raise ValueError(f"theta has shape {theta.shape}; the net has {n} parameters.")
    ref = params[0]
    with torch.no_grad():
        torch.nn.utils.vector_to_parameters(torch.as_tensor(theta, dtype=ref.dtype, device=ref.device), params)


def _softplus(z: ca.SX | ca.MX) -> ca.SX | ca.MX:
    # Overflow-free form of log(1 + exp(z)); its derivative, the sigmoid, is continuous.
    return ca.fmax(z, 0) + ca.log1p(ca.exp(-ca.fabs(z)))


def casadi_value_expr(spec: ValueSpec, s: ca.SX | ca.MX, theta: ca.SX | ca.MX) -> ca.SX | ca.MX:
    """The value of input columns ``s (n_in, M)`` as a row ``(1, M)``, with weights ``theta (n_params,)``.

    Several columns are evaluated as one matrix product per layer, which is how the DMPC stage terms stay fast.
    """
    h = s / ca.DM(spec.scale)
    offset = 0
    n_layers = len(spec.layer_sizes)
    for i, (n_in, n_out) in enumerate(spec.layer_sizes):
        # torch stores W (out, in) row-major; CasADi reshapes column-major, so read it as (in, out) and transpose.
        w = ca.reshape(theta[offset : offset + n_in * n_out], n_in, n_out).T
        offset += n_in * n_out
        b = theta[offset : offset + n_out]
        offset += n_out
        h = ca.mtimes(w, h) + ca.repmat(b, 1, h.shape[1])
        if i < n_layers - 1:
            h = ca.tanh(h) if spec.activation == "tanh" else _softplus(h)
    if spec.output == "nonpositive":
        return -spec.output_scale * _softplus(h)
    return spec.output_scale * h


def casadi_value(spec: ValueSpec, sym: type = ca.SX) -> ca.Function:
    """``Function('V', [s (n_in,), theta (n_params,)], [V (1,)])`` mirroring :class:`ValueNet` exactly.

    :param spec: the architecture
    :param sym: ``ca.SX`` (scalar graph, fastest for one input) or ``ca.MX`` (matrix graph)
    """
    s = sym.sym("s", spec.n_in)
    theta = sym.sym("theta", spec.n_params)
    return ca.Function("V", [s, theta], [casadi_value_expr(spec, s, theta)], ["s", "theta"], ["V"])


def _tanh(a: ca.MX) -> ca.MX:
    # tanh through one exp: CasADi evaluates MX tanh elementwise at about 30 ns an entry on this 2-core VM and exp at
    # about 13 ns, and the DMPC oracle at N = 20 takes 2 x 64 x 21 of them (that was a third of its time). The form
    # 1 - 2 / (e^{2a} + 1) saturates cleanly (e^{2a} = inf gives 1) and differs from tanh by a few 1e-16.
    return 1 - 2 / (ca.exp(2 * a) + 1)


def _act_derivs(spec: ValueSpec, a: ca.MX) -> tuple[ca.MX, ca.MX]:
    # Activation and its first derivative, elementwise.
    if spec.activation == "tanh":
        h = _tanh(a)
        return h, 1 - h * h
    sig = 1 / (1 + ca.exp(-a))
    return _softplus(a), sig


def _act_second(spec: ValueSpec, h: ca.MX, d1: ca.MX, h_dot: ca.MX) -> ca.MX:
    # act''(a) * a_dot, written with h_dot = act'(a) * a_dot: tanh'' = -2 h tanh', softplus'' = sigma (1 - sigma).
    if spec.activation == "tanh":
        return -2 * h * h_dot
    return (1 - d1) * h_dot


def _out_derivs(spec: ValueSpec, z: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
    c = spec.output_scale
    if spec.output == "nonpositive":
        sig = 1 / (1 + ca.exp(-z))
        return -c * _softplus(z), -c * sig, -c * sig * (1 - sig)
    return c * z, c * ca.DM.ones(z.shape), ca.DM.zeros(z.shape)


def available_blas(blas: str) -> str:
    """``blas`` if this CasADi build can load it, else ``"reference"`` (with a warning); ValueError if unknown."""
    if blas not in BLAS_BACKENDS:
        raise ValueError(f"blas={blas!r} is not allowed; allowed: {BLAS_BACKENDS}.")
    if blas != "reference" and not ca.has_blas(blas):
        warnings.warn(f"CasADi has no {blas!r} BLAS plugin here; the value network uses the reference kernel.", stacklevel=2)
        return "reference"
    return blas


def casadi_value_oracle(
    spec: ValueSpec, s: ca.MX, theta: ca.MX, direction: ca.MX | None = None, blas: str = "reference"
) -> tuple[ca.MX, ca.MX, ca.MX | None]:
    """Value, gradient and (optionally) Hessian-vector product of ``M`` input columns, as matrix products.

    The MPC needs, per stage, ``V``, ``dV/ds`` and (for the DMPC stage term's gradient) ``d^2V/ds^2 q``. Written out
    by hand (forward pass, backward pass, and their tangents along ``q``), all ``M`` columns share one matrix product
    per layer and pass, which is several times cheaper than CasADi's generic AD on the same graph.

    :param spec: the architecture
    :param s: inputs ``(n_in, M)``
    :param theta: weights ``(n_params,)``
    :param direction: directions ``q (n_in, M)`` for the Hessian-vector products, or None
    :param blas: kernel of the dense products, one of ``BLAS_BACKENDS`` (assumed available, see
        :func:`available_blas`); with 21 columns of 64 (DMPC at N = 20) ``classic`` was 3.5x faster than
        ``reference`` on a 2-core VM, and ``blasfeo`` (built for a generic target) only 1.2x
    :return: ``V (1, M)``, ``G = dV/ds (n_in, M)``, ``HQ = d^2V/ds^2 q (n_in, M)`` or None
    """
    inv_scale = ca.DM(1.0 / spec.scale)
    m = s.shape[1]

    def mtimes(a: ca.MX, b: ca.MX) -> ca.MX:
        return ca.mtimes(a, b) if blas == "reference" else ca.mtimes(a, b, blas)

    weights, weights_t, biases = [], [], []
    offset = 0
    for n_in, n_out in spec.layer_sizes:
        # torch's row-major W (out, in) read column-major is W^T (in, out): the backward pass uses it as it is.
        w_t = ca.reshape(theta[offset : offset + n_in * n_out], n_in, n_out)
        weights_t.append(w_t)
        weights.append(w_t.T)
        offset += n_in * n_out
        biases.append(theta[offset : offset + n_out])
        offset += n_out
    hvp = direction is not None
    h = s * ca.repmat(inv_scale, 1, m)
    h_dot = direction * ca.repmat(inv_scale, 1, m) if hvp else None
    d1s, curv_dots = [], []
    for w, b in zip(weights[:-1], biases[:-1], strict=True):
        if hvp:
            # One product for the primal and the tangent columns.
            both = mtimes(w, ca.horzcat(h, h_dot))
            a, a_dot = both[:, :m] + ca.repmat(b, 1, m), both[:, m:]
        else:
            a, a_dot = mtimes(w, h) + ca.repmat(b, 1, m), None
        h, d1 = _act_derivs(spec, a)
        d1s.append(d1)
        if hvp:
            h_dot = d1 * a_dot
            curv_dots.append(_act_second(spec, h, d1, h_dot))  # act''(a) a_dot, for the backward tangent
    w_out, w_out_t, b_out = weights[-1], weights_t[-1], biases[-1]
    z = mtimes(w_out, h) + ca.repmat(b_out, 1, m)
    v, dv, d2v = _out_derivs(spec, z)
    # Backward: grad wrt the layer output, then through the activations; tangents alongside.
    g = mtimes(w_out_t, dv)  # (width, M)
    g_dot = mtimes(w_out_t, d2v * mtimes(w_out, h_dot)) if hvp else None
    for i in range(len(weights) - 2, -1, -1):
        delta = g * d1s[i]
        delta_dot = g_dot * d1s[i] + g * curv_dots[i] if hvp else None
        w_t = weights_t[i]
        if hvp:
            both = mtimes(w_t, ca.horzcat(delta, delta_dot))
            g, g_dot = both[:, :m], both[:, m:]
        else:
            g = mtimes(w_t, delta)
    grad = g * ca.repmat(inv_scale, 1, m)
    hq = g_dot * ca.repmat(inv_scale, 1, m) if hvp else None
    return v, grad, hq
