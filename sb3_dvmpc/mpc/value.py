"""The value network, written once in torch and mirrored exactly in CasADi with its weights as one parameter vector.

The MPC needs the critic ``V(s)`` inside its optimisation problem, and the critic changes after every training step.
So the CasADi copy takes the weights ``theta`` as an *input* of the function (the approach that do-mpc and l4casadi
recommend for small MLPs): loading new weights only changes a parameter value, nothing is rebuilt.

Both copies are built from one :class:`ValueSpec`. The net reads the scaled input ``s~ = (s - input_offset) /
input_scale`` and computes a scalar ``z(s~)`` with one of two architectures:

* ``"mlp"``: hidden layers ``h = act(W h + b)`` with a smooth activation (``tanh`` or ``softplus``; never ReLU, the
  SQP differentiates the value), then ``z = W h + b``: the paper's network.
* ``"icnn"``: an input-convex network (Amos, Xu and Kolter, ICML 2017): ``h_0 = softplus(W_0 s~ + b_0)``,
  ``h_i = softplus(W_i h_(i-1) + P_i s~ + b_i)`` with ``W_i >= 0`` elementwise, and ``z = W_L h + P_L s~ + b_L`` with
  ``W_L >= 0``. A nonnegative sum of convex nondecreasing functions of convex functions is convex, so ``z`` is
  convex in ``s~``. The nonnegative weights are ``softplus`` of free parameters in torch; the CasADi mirror reads the
  nonnegative weights themselves (:meth:`ValueNet.mpc_parameters`).

Then the output, with the optional quadratic envelope ``q = envelope / 2 * |s~|^2``:

* ``"nonpositive"``: ``V = -output_scale * softplus(z + q)``, for tasks whose rewards are all <= 0, so that the value
  cannot promise more than zero where it extrapolates;
* ``"linear"``: ``V = output_scale * (z - q)`` (``"mlp"``) or ``V = -output_scale * (z + q)`` (``"icnn"``, concave).

Why the two additions. An MPC does not query the value where it was fitted: it searches the whole reachable set for
the highest value, and a network that extrapolates upward off its data is where it goes (DMPC, which plans on the
value alone, drives off the track there). With ``"icnn"`` and ``"nonpositive"``, ``V`` is concave in ``s~``: it has no
local maxima apart from its global one, and it cannot rise again off the data once it falls. The envelope makes
``-V`` grow at least quadratically in every direction, so that ``V`` has a bounded maximiser (a concave value without
it can still rise towards 0 linearly off the data). ``z``'s affine part moves the envelope's centre, so only its
curvature is fixed. The input offset is the task's goal when the prediction model names one (``value_input_goal``;
else the goal derived from its reward, :mod:`sb3_dvmpc.mpc.goal`), and the input-convex net's passthroughs start at
zero: the untrained value then peaks at the goal (a weak, optimistic prior at the one place the task defines), so
that a sparse-reward DMPC heads for the goal from its first episode instead of settling wherever an untrained net
happens to peak.

MPC parameter order (:meth:`ValueNet.mpc_parameters`): layer by layer from the input, each layer's weight matrix
``W`` ``(out, in)`` flattened row-major (torch's order), its bias ``(out,)``, then (``"icnn"``, layers after the first)
its passthrough ``P`` ``(out, n_in)`` row-major. For ``"mlp"`` that is the order of ``net.parameters()``, so it equals
:func:`flat_parameters`.
"""

from __future__ import annotations

import functools
import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import torch
from torch import nn

ARCHITECTURES: tuple[str, ...] = ("mlp", "icnn")
"""The value networks (see the module docstring)."""
ACTIVATIONS: tuple[str, ...] = ("tanh", "softplus")
OUTPUTS: tuple[str, ...] = ("nonpositive", "linear")


@dataclass(frozen=True)
class ValueSpec:
    """Architecture of the value network, from which both the torch net and its CasADi mirror are built."""

    n_in: int
    """Number of inputs (the prediction model's ``n_value``)."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer widths; ``()`` gives an affine ``z``."""
    activation: str = "tanh"
    """Hidden activation, one of ``ACTIVATIONS`` (smooth ones only: the SQP differentiates the value). ``"icnn"``
    needs a convex nondecreasing one: ``"softplus"``."""
    output: str = "nonpositive"
    """``"nonpositive"``: ``V = -output_scale * softplus(z + q)`` (all rewards <= 0); ``"linear"``: see the module."""
    input_scale: tuple[float, ...] | None = None
    """Fixed per-input scale: the net reads ``(s - input_offset) / input_scale``. ``None`` means ones."""
    output_scale: float = 1.0
    """Fixed factor on the output (the value's typical magnitude), so that the net's raw output stays of order 1."""
    architecture: str = "mlp"
    """One of ``ARCHITECTURES``: ``"mlp"`` (the paper's) or ``"icnn"`` (input-convex: a concave value). The spec's
    defaults are the paper's value, the plain network a caller of :class:`ValueNet` starts from; the policy's defaults,
    ``"icnn"`` with envelope 0.7, are the package's design and live in :class:`~sb3_dvmpc.policies.MpcPolicy`, which
    always passes both."""
    envelope: float = 0.0
    """Curvature ``kappa >= 0`` of the quadratic envelope ``q = kappa / 2 * |s~|^2`` in the scaled input (0: none)."""
    input_offset: tuple[float, ...] | None = None
    """Fixed per-input offset, the centre of the scaled input (and of the envelope). ``None`` means zeros."""
    goal_peak: bool = False
    """``"icnn"`` only: put the value's global maximum at the input offset (the task's goal) by construction, with
    ``z`` replaced by its Bregman divergence from the offset plus the output bias (see the module docstring)."""
    envelope_matrix: tuple[tuple[float, ...], ...] | None = None
    """An extra fixed curvature ``M`` (symmetric PSD, ``(n_in, n_in)``, in the scaled input) of the envelope, which
    becomes ``q = 1/2 s~^T (kappa I + M) s~``: the couplings a diagonal envelope cannot give, such as an LQR cost-to-go
    at the goal (:mod:`sb3_dvmpc.mpc.lqr`). ``None``: none."""

    def __post_init__(self) -> None:
        if not (isinstance(self.n_in, (int, np.integer)) and self.n_in >= 1):
            raise ValueError(f"ValueSpec.n_in={self.n_in!r} must be an int >= 1.")
        arch = tuple(self.net_arch)
        if any(not isinstance(w, (int, np.integer)) or w < 1 for w in arch):
            raise ValueError(f"ValueSpec.net_arch={self.net_arch!r} must be a sequence of ints >= 1.")
        object.__setattr__(self, "net_arch", tuple(int(w) for w in arch))
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"ValueSpec.architecture={self.architecture!r} is not allowed; allowed: {ARCHITECTURES}.")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"ValueSpec.activation={self.activation!r} is not allowed; allowed: {ACTIVATIONS}.")
        if self.architecture == "icnn" and self.activation != "softplus":
            raise ValueError(
                f"ValueSpec.activation={self.activation!r} with architecture='icnn': an input-convex network needs a "
                "convex nondecreasing activation; allowed: 'softplus'."
            )
        if self.goal_peak and self.architecture != "icnn":
            raise ValueError(
                f"ValueSpec.goal_peak=True needs architecture='icnn' (a convex z, whose Bregman divergence is >= 0), not "
                f"{self.architecture!r}."
            )
        if self.output not in OUTPUTS:
            raise ValueError(f"ValueSpec.output={self.output!r} is not allowed; allowed: {OUTPUTS}.")
        if self.input_scale is not None:
            scale = tuple(float(s) for s in self.input_scale)
            if len(scale) != self.n_in or not all(np.isfinite(s) and s > 0 for s in scale):
                raise ValueError(
                    f"ValueSpec.input_scale={self.input_scale!r} must hold n_in={self.n_in} finite positive numbers."
                )
            object.__setattr__(self, "input_scale", scale)
        if self.input_offset is not None:
            offset = tuple(float(s) for s in self.input_offset)
            if len(offset) != self.n_in or not all(np.isfinite(s) for s in offset):
                raise ValueError(f"ValueSpec.input_offset={self.input_offset!r} must hold n_in={self.n_in} finite numbers.")
            object.__setattr__(self, "input_offset", offset)
        if not (np.isfinite(self.output_scale) and self.output_scale > 0):
            raise ValueError(f"ValueSpec.output_scale={self.output_scale!r} must be finite and > 0.")
        if not (isinstance(self.envelope, (int, float)) and math.isfinite(self.envelope) and self.envelope >= 0):
            raise ValueError(f"ValueSpec.envelope={self.envelope!r} must be a finite number >= 0.")
        object.__setattr__(self, "envelope", float(self.envelope))
        if self.envelope_matrix is not None:
            object.__setattr__(self, "envelope_matrix", _checked_matrix(self.envelope_matrix, self.n_in))

    @property
    def scale(self) -> np.ndarray:
        """The input scale as an array ``(n_in,)``."""
        return np.ones(self.n_in) if self.input_scale is None else np.asarray(self.input_scale, dtype=float)

    @property
    def offset(self) -> np.ndarray:
        """The input offset as an array ``(n_in,)``."""
        return np.zeros(self.n_in) if self.input_offset is None else np.asarray(self.input_offset, dtype=float)

    @property
    def layer_sizes(self) -> list[tuple[int, int]]:
        """``(in, out)`` of every weight matrix ``W``, the output layer's included."""
        widths = [self.n_in, *self.net_arch, 1]
        return list(zip(widths[:-1], widths[1:], strict=True))

    def has_passthrough(self, layer: int) -> bool:
        """True if layer ``layer`` (0-based) reads the input through a passthrough ``P`` (``"icnn"``, after layer 0)."""
        return self.architecture == "icnn" and layer > 0

    @property
    def n_params(self) -> int:
        """Length of the flat MPC parameter vector (and of the torch parameters)."""
        return sum(i * o + o + (o * self.n_in if self.has_passthrough(k) else 0) for k, (i, o) in enumerate(self.layer_sizes))

    @property
    def envelope_curvature(self) -> np.ndarray | None:
        """The envelope's whole curvature ``kappa I + M`` ``(n_in, n_in)`` when ``envelope_matrix`` is set, else
        ``None`` (then the envelope is ``kappa / 2 |s~|^2``, computed as such)."""
        if self.envelope_matrix is None:
            return None
        return self.envelope * np.eye(self.n_in) + np.asarray(self.envelope_matrix, dtype=float)

    @property
    def concave(self) -> bool:
        """True if ``V`` is concave in its input for any weights (``"icnn"``, either output)."""
        return self.architecture == "icnn"

    @property
    def sign(self) -> float:
        """``+1`` if ``V`` falls as ``z`` falls (``"mlp"``, ``"linear"``), else ``-1`` (``V`` falls as ``z`` rises)."""
        return 1.0 if (self.architecture == "mlp" and self.output == "linear") else -1.0


def _checked_matrix(matrix: Any, n: int) -> tuple[tuple[float, ...], ...]:
    """``matrix`` as nested float tuples, if it is a finite symmetric PSD ``(n, n)`` matrix; else ``ValueError``."""
    m = np.asarray(matrix, dtype=float)
    ok = m.shape == (n, n) and np.all(np.isfinite(m)) and np.allclose(m, m.T, atol=1e-9 * (1 + np.abs(m).max()))
    if not ok or np.linalg.eigvalsh((m + m.T) / 2).min() < -1e-9 * (1 + np.abs(m).max()):
        raise ValueError(f"ValueSpec.envelope_matrix must be a finite symmetric PSD ({n}, {n}) matrix, got {matrix!r}.")
    return tuple(tuple(float(v) for v in row) for row in (m + m.T) / 2)


def _inverse_softplus(y: torch.Tensor) -> torch.Tensor:
    return y + torch.log(-torch.expm1(-y))


class ValueNet(nn.Module):
    """The critic ``V(s)`` (see the module docstring), mirrored by :func:`casadi_value`.

    :param spec: the architecture (see :class:`ValueSpec`)
    """

    def __init__(self, spec: ValueSpec) -> None:
        super().__init__()
        self.spec = spec
        if spec.architecture == "mlp":
            layers: list[nn.Module] = []
            for i, (n_in, n_out) in enumerate(spec.layer_sizes):
                layers.append(nn.Linear(n_in, n_out))
                if i < len(spec.layer_sizes) - 1:
                    layers.append(nn.Tanh() if spec.activation == "tanh" else nn.Softplus())
            self.mlp = nn.Sequential(*layers)
        else:
            self._init_icnn(spec)
        # A buffer: saved with the state dict and moved with .to(), but not a trained parameter.
        self.register_buffer("input_scale", torch.as_tensor(spec.scale, dtype=torch.float32))
        self.register_buffer("input_offset", torch.as_tensor(spec.offset, dtype=torch.float32))

    def _init_icnn(self, spec: ValueSpec) -> None:
        sizes = spec.layer_sizes
        self.first = nn.Linear(sizes[0][0], sizes[0][1])
        # Free parameters of the nonnegative weights W_i = softplus(raw_i), initialised so that W_i is about
        # U(0.2, 1.8) / fan_in: each unit then sums its inputs' activations to order one.
        raws = [torch.empty(o, i).uniform_(0.2, 1.8) / i for i, o in sizes[1:]]
        self.raw_weights = nn.ParameterList([nn.Parameter(_inverse_softplus(w)) for w in raws])
        self.passthrough = nn.ModuleList([nn.Linear(spec.n_in, o) for _, o in sizes[1:]])
        # Zero passthroughs: the untrained z is nearly flat, so the untrained value peaks at the input's centre.
        with torch.no_grad():
            for p in self.passthrough:
                p.weight.zero_()

    def layers(self) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]]:
        """``(W, b, P or None)`` of every layer, as the forward pass uses them (``"icnn"``: ``W = softplus(raw)``)."""
        if self.spec.architecture == "mlp":
            linears = [m for m in self.mlp if isinstance(m, nn.Linear)]
            return [(m.weight, m.bias, None) for m in linears]
        out = [(self.first.weight, self.first.bias, None)]
        for raw, p in zip(self.raw_weights, self.passthrough, strict=True):
            out.append((nn.functional.softplus(raw), p.bias, p.weight))
        return out

    def inner(self, s: torch.Tensor) -> torch.Tensor:
        """``z(s~)`` (plus or minus the envelope, see :attr:`ValueSpec.sign`) of inputs ``(..., n_in)``, as ``(...,)``."""
        spec = self.spec
        x = (s - self.input_offset) / self.input_scale
        z = self.mlp(x).squeeze(-1) if spec.architecture == "mlp" else self._icnn(x)
        if spec.goal_peak:
            # z(x) - z(0) - dz/dx(0) x + b_out: convex, its minimum b_out at x = 0 (the offset).
            z0, g0 = self._at_offset()
            z = z - z0 - torch.sum(x * g0, dim=-1) + self.layers()[-1][1].squeeze(-1)
        curvature = spec.envelope_curvature
        if curvature is not None:
            k = torch.as_tensor(curvature, dtype=x.dtype, device=x.device)
            z = z - spec.sign * 0.5 * torch.sum((x @ k) * x, dim=-1)
        elif spec.envelope > 0:
            z = z - spec.sign * 0.5 * spec.envelope * torch.sum(x * x, dim=-1)
        return z

    def _icnn(self, x: torch.Tensor) -> torch.Tensor:
        layers, h = self.layers(), x
        for i, (w, b, p) in enumerate(layers):
            a = nn.functional.linear(h, w, b) + (0 if p is None else nn.functional.linear(x, p))
            h = nn.functional.softplus(a) if i < len(layers) - 1 else a
        return h.squeeze(-1)

    def _at_offset(self) -> tuple[torch.Tensor, torch.Tensor]:
        # z and dz/dx at x = 0; differentiable in the weights when the caller records gradients (training).
        outer = torch.is_grad_enabled()
        with torch.enable_grad():
            x0 = torch.zeros(1, self.spec.n_in, dtype=self.input_scale.dtype, device=self.input_scale.device)
            x0.requires_grad_(True)
            z0 = self._icnn(x0).sum()
            (g0,) = torch.autograd.grad(z0, x0, create_graph=outer)
        return (z0, g0[0]) if outer else (z0.detach(), g0[0].detach())

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """Value ``(...,)`` of inputs ``(..., n_in)``."""
        y = self.inner(s)
        c = self.spec.output_scale
        if self.spec.output == "nonpositive":
            return -c * nn.functional.softplus(y)
        return self.spec.sign * c * y

    def mpc_parameters(self) -> np.ndarray:
        """The flat float64 vector ``(n_params,)`` that the CasADi mirror reads, in the order documented in this module
        (for ``"mlp"`` equal to :func:`flat_parameters`)."""
        parts: list[torch.Tensor] = []
        with torch.no_grad():
            for w, b, p in self.layers():
                parts += [w.reshape(-1), b.reshape(-1)] + ([] if p is None else [p.reshape(-1)])
            return torch.cat(parts).to(torch.float64).cpu().numpy()

    def weight_norm(self) -> torch.Tensor:
        """``sum |theta|^2`` over the weights the forward pass uses (for ``"icnn"`` the nonnegative ``W``, so that
        weight decay shrinks them towards 0, not their free parameters towards ``softplus(0)``)."""
        total = torch.zeros((), device=self.input_scale.device)
        for w, b, p in self.layers():
            total = total + torch.sum(w**2) + torch.sum(b**2) + (0 if p is None else torch.sum(p**2))
        return total


def flat_parameters(net: nn.Module) -> np.ndarray:
    """The net's torch parameters as one float64 vector, in ``net.parameters()`` order (the MPC reads
    :meth:`ValueNet.mpc_parameters`, which equals this for ``"mlp"``)."""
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


def _unpack(spec: ValueSpec, theta: ca.SX | ca.MX) -> list[tuple[ca.SX | ca.MX, ca.SX | ca.MX, ca.SX | ca.MX | None]]:
    """``(W^T (in, out), b (out,), P^T (n_in, out) or None)`` of every layer from the flat MPC parameters."""
    out, offset = [], 0
    for k, (n_in, n_out) in enumerate(spec.layer_sizes):
        # torch's row-major (out, in) read column-major is the transpose (in, out).
        w_t = ca.reshape(theta[offset : offset + n_in * n_out], n_in, n_out)
        offset += n_in * n_out
        b = theta[offset : offset + n_out]
        offset += n_out
        p_t = None
        if spec.has_passthrough(k):
            p_t = ca.reshape(theta[offset : offset + spec.n_in * n_out], spec.n_in, n_out)
            offset += spec.n_in * n_out
        out.append((w_t, b, p_t))
    return out


def _output(spec: ValueSpec, y: ca.SX | ca.MX) -> ca.SX | ca.MX:
    c = spec.output_scale
    if spec.output == "nonpositive":
        return -c * _softplus(y)
    return spec.sign * c * y


def _at_offset(spec: ValueSpec, layers: list, mtimes=ca.mtimes) -> tuple:  # type: ignore[no-untyped-def, type-arg]
    """``z(0)`` and ``dz/dx (0)`` (``(n_in, 1)``) of the raw network at the offset, by a forward and a backward pass."""
    h = ca.DM.zeros(spec.n_in, 1)
    d1s = []
    for w_t, b, _ in layers[:-1]:
        h, d1 = _act_derivs(spec, mtimes(w_t.T, h) + b)  # the passthrough's P x vanishes at x = 0
        d1s.append(d1)
    z0 = mtimes(layers[-1][0].T, h) + layers[-1][1]
    g0, _ = _backward(spec, layers, d1s, None, 1, mtimes)
    return z0, g0


def _goal_peak(spec: ValueSpec, layers: list, z: ca.MX, grad: ca.MX | None, x: ca.MX, mtimes=ca.mtimes):  # type: ignore[no-untyped-def, type-arg]
    """``z`` and its gradient (if given) with the Bregman divergence from the offset in place of the raw network."""
    z0, g0 = _at_offset(spec, layers, mtimes)
    m = x.shape[1]
    z = z - ca.repmat(z0 - layers[-1][1], 1, m) - mtimes(g0.T, x)
    return z, (None if grad is None else grad - ca.repmat(g0, 1, m))


def casadi_value_expr(spec: ValueSpec, s: ca.SX | ca.MX, theta: ca.SX | ca.MX) -> ca.SX | ca.MX:
    """The value of input columns ``s (n_in, M)`` as a row ``(1, M)``, with weights ``theta (n_params,)``.

    One symbolic expression, differentiable by CasADi's AD: the NLP objective of the ipopt reference, tests and plots
    use it. The SQP's QPs use :func:`casadi_value_oracle` instead, whose value, gradient and Hessian-vector products
    are written out as matrix products over all columns at once.
    """
    m = s.shape[1]
    x = (s - ca.repmat(ca.DM(spec.offset), 1, m)) / ca.repmat(ca.DM(spec.scale), 1, m)
    layers = _unpack(spec, theta)
    h = x
    for i, (w_t, b, p_t) in enumerate(layers):
        a = ca.mtimes(w_t.T, h) + ca.repmat(b, 1, m)
        if p_t is not None:
            a = a + ca.mtimes(p_t.T, x)
        if i < len(layers) - 1:
            h = ca.tanh(a) if spec.activation == "tanh" else _softplus(a)
        else:
            h = a
    if spec.goal_peak:
        h, _ = _goal_peak(spec, layers, h, None, x)
    if spec.envelope_curvature is not None:
        h = h - spec.sign * 0.5 * ca.sum1(x * ca.mtimes(ca.DM(spec.envelope_curvature), x))
    elif spec.envelope > 0:
        h = h - spec.sign * 0.5 * spec.envelope * ca.sum1(x * x)
    return _output(spec, h)


def casadi_value(spec: ValueSpec, sym: type = ca.SX) -> ca.Function:
    """``Function('V', [s (n_in,), theta (n_params,)], [V (1,)])`` mirroring :class:`ValueNet` exactly.

    :param spec: the architecture
    :param sym: ``ca.SX`` (scalar graph, fastest for one input) or ``ca.MX`` (matrix graph)
    """
    s = sym.sym("s", spec.n_in)
    theta = sym.sym("theta", spec.n_params)
    return ca.Function("V", [s, theta], [casadi_value_expr(spec, s, theta)], ["s", "theta"], ["V"])


def _tanh(a: ca.MX) -> ca.MX:
    # tanh through one exp: CasADi's elementwise MX tanh costs more than an exp, and the DMPC oracle takes one per
    # hidden unit and query point. The form 1 - 2 / (e^{2a} + 1) saturates cleanly (e^{2a} = inf gives 1) and differs
    # from tanh by a few 1e-16.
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


def _out_derivs(spec: ValueSpec, y: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
    # V, dV/dy and d2V/dy2 of the output map, elementwise.
    c = spec.output_scale
    if spec.output == "nonpositive":
        sig = 1 / (1 + ca.exp(-y))
        return -c * _softplus(y), -c * sig, -c * sig * (1 - sig)
    k = spec.sign * c
    return k * y, k * ca.DM.ones(y.shape), ca.DM.zeros(y.shape)


def limit_blas_threads(threads: int | None) -> None:
    """Set ``OPENBLAS_NUM_THREADS`` to ``threads`` for CasADi's bundled OpenBLAS (:attr:`MpcSettings.blas_threads
    <sb3_dvmpc.mpc.settings.MpcSettings.blas_threads>`), unless it is set already or ``threads`` is ``None``.

    OpenBLAS reads the variable when CasADi first loads it, at the value network's first product, after numpy's own
    OpenBLAS is loaded (so numpy is unaffected); once loaded, it keeps its count."""
    if threads is not None:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", str(threads))


@functools.cache
def _dense_kernel() -> str:
    # The BLAS CasADi was built with (its "classic" plugin, OpenBLAS in the PyPI wheels): on the oracle's dense
    # products it is much faster than CasADi's default triple loop ("reference"), the fallback where it is missing.
    if ca.has_blas("classic"):
        return "classic"
    warnings.warn("CasADi has no 'classic' BLAS plugin here; the value network uses the reference kernel.", stacklevel=3)
    return "reference"


def _dense_mtimes(a: ca.MX, b: ca.MX) -> ca.MX:
    """``a @ b`` for the oracles' dense numeric MX products, through :func:`_dense_kernel`'s BLAS."""
    return ca.mtimes(a, b, _dense_kernel())


def casadi_value_oracle(
    spec: ValueSpec, s: ca.MX, theta: ca.MX, direction: ca.MX | None = None
) -> tuple[ca.MX, ca.MX, ca.MX | None]:
    """Value, gradient and (optionally) Hessian-vector product of ``M`` input columns, as matrix products.

    The MPC needs, per stage, ``V``, ``dV/ds`` and (for the DMPC stage term's gradient) ``d^2V/ds^2 q``. Written out
    by hand (forward pass, backward pass, and their tangents along ``q``), all ``M`` columns share one matrix product
    per layer and pass, which is several times cheaper than CasADi's generic AD on the same graph.

    :param spec: the architecture
    :param s: inputs ``(n_in, M)``
    :param theta: weights ``(n_params,)``, the MPC order (:meth:`ValueNet.mpc_parameters`)
    :param direction: directions ``q (n_in, M)`` for the Hessian-vector products, or None
    :return: ``V (1, M)``, ``G = dV/ds (n_in, M)``, ``HQ = d^2V/ds^2 q (n_in, M)`` or None
    """
    inv_scale = ca.DM(1.0 / spec.scale)
    m = s.shape[1]
    layers = _unpack(spec, theta)
    hvp = direction is not None
    x = (s - ca.repmat(ca.DM(spec.offset), 1, m)) * ca.repmat(inv_scale, 1, m)
    x_dot = direction * ca.repmat(inv_scale, 1, m) if hvp else None
    h, h_dot = x, x_dot
    d1s, curv_dots = [], []
    for w_t, b, p_t in layers[:-1]:
        # One product for the primal and the tangent columns (and the passthrough's).
        a, a_dot = _affine(_dense_mtimes, w_t, b, p_t, h, h_dot, x, x_dot, m)
        h, d1 = _act_derivs(spec, a)
        d1s.append(d1)
        if hvp:
            h_dot = d1 * a_dot
            curv_dots.append(_act_second(spec, h, d1, h_dot))  # act''(a) a_dot, for the backward tangent
    w_out_t, b_out, p_out_t = layers[-1]
    y, y_dot = _affine(_dense_mtimes, w_out_t, b_out, p_out_t, h, h_dot, x, x_dot, m)
    kappa = spec.envelope
    grad_y, grad_y_dot = _backward(spec, layers, d1s, curv_dots if hvp else None, m, _dense_mtimes)
    if spec.goal_peak:  # an affine change: the Hessian terms are unchanged
        y, grad_y = _goal_peak(spec, layers, y, grad_y, x, _dense_mtimes)
    if spec.envelope_curvature is not None:
        k, y, grad_y = _matrix_envelope(spec, x, y, grad_y)
        grad_y_dot = grad_y_dot - spec.sign * ca.mtimes(k, x_dot) if hvp else None
    elif kappa > 0:
        y = y - spec.sign * 0.5 * kappa * ca.sum1(x * x)
        grad_y = grad_y - spec.sign * kappa * x
        grad_y_dot = grad_y_dot - spec.sign * kappa * x_dot if hvp else None
    v, dv, d2v = _out_derivs(spec, y)
    grad = ca.repmat(dv, spec.n_in, 1) * grad_y * ca.repmat(inv_scale, 1, m)
    if not hvp:
        return v, grad, None
    y_rate = ca.sum1(grad_y * x_dot)  # dy along the direction, (1, M)
    hq = (ca.repmat(d2v * y_rate, spec.n_in, 1) * grad_y + ca.repmat(dv, spec.n_in, 1) * grad_y_dot) * ca.repmat(
        inv_scale, 1, m
    )
    return v, grad, hq


def _matrix_envelope(spec: ValueSpec, x: ca.MX, y: ca.MX, grad_y: ca.MX) -> tuple[ca.DM, ca.MX, ca.MX]:
    """The full envelope ``q = 1/2 x^T K x`` (``K = kappa I + M``) taken off ``y (1, M)`` and its gradient off
    ``grad_y (n, M)``, for scaled inputs ``x (n, M)``; returns ``K`` too (for the tangent or the Hessian)."""
    k = ca.DM(spec.envelope_curvature)
    kx = ca.mtimes(k, x)
    return k, y - spec.sign * 0.5 * ca.sum1(x * kx), grad_y - spec.sign * kx


def _backward(spec: ValueSpec, layers: list, d1s: list, curv_dots: list | None, m: int, mtimes):  # type: ignore[no-untyped-def, type-arg]
    # The gradient of the output y w.r.t. the scaled input (n, M), and with curv_dots (act''(a_i) a_i_dot per layer)
    # its tangent along the forward pass's direction.
    hvp = curv_dots is not None
    w_out_t, _, p_out_t = layers[-1]
    g = ca.repmat(w_out_t, 1, m)  # dy/dh of the last hidden layer
    gx = ca.repmat(p_out_t, 1, m) if p_out_t is not None else ca.DM.zeros(spec.n_in, m)
    g_dot = ca.DM.zeros(g.shape) if hvp else None
    gx_dot = ca.DM.zeros(spec.n_in, m) if hvp else None
    for i in range(len(layers) - 2, -1, -1):
        delta = g * d1s[i]
        delta_dot = g_dot * d1s[i] + g * curv_dots[i] if hvp else None
        w_t, _, p_t = layers[i]
        stacked = ca.horzcat(delta, delta_dot) if hvp else delta
        back = mtimes(w_t, stacked)
        if p_t is not None:
            side = mtimes(p_t, stacked)
            gx, gx_dot = gx + side[:, :m], (gx_dot + side[:, m:] if hvp else None)
        g, g_dot = back[:, :m], (back[:, m:] if hvp else None)
    # The first layer's W^T delta is w.r.t. the scaled input itself.
    return g + gx, (g_dot + gx_dot if hvp else None)


def _affine(mtimes, w_t, b, p_t, h, h_dot, x, x_dot, m):  # type: ignore[no-untyped-def]
    # a = W h + b (+ P x) and its tangent a_dot = W h_dot (+ P x_dot), sharing one product per matrix.
    w = w_t.T
    if h_dot is None:
        a = mtimes(w, h) + ca.repmat(b, 1, m)
        if p_t is not None:
            a = a + mtimes(p_t.T, x)
        return a, None
    both = mtimes(w, ca.horzcat(h, h_dot))
    a, a_dot = both[:, :m] + ca.repmat(b, 1, m), both[:, m:]
    if p_t is not None:
        side = mtimes(p_t.T, ca.horzcat(x, x_dot))
        a, a_dot = a + side[:, :m], a_dot + side[:, m:]
    return a, a_dot


def _repeat_columns(a: ca.MX, times: int) -> ca.MX:
    # (r, M) -> (r, times M) with every column repeated `times` times in a row (point-major blocks).
    return ca.reshape(ca.repmat(a, times, 1), a.shape[0], times * a.shape[1])


def casadi_value_hessian(spec: ValueSpec, s: ca.MX, theta: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
    """Value, gradient and the exact input Hessian of ``M`` input columns, as matrix products.

    For a network whose layers are ``a_i = W_i h_(i-1) + P_i s~ + b_i``, ``h_i = act(a_i)``, the Hessian of its
    output is ``sum_i J_i^T diag(delta_i * act''(a_i)) J_i`` with the forward Jacobians ``J_i = da_i/ds~`` and the
    backward sensitivities ``delta_i = dz/dh_i``: one forward pass of ``n_in`` tangents per point, instead of the
    ``n_in`` forward-and-backward tangents of Hessian-vector products. For ``"icnn"`` every term is PSD
    (``delta_i >= 0``, softplus'' > 0), so ``-d^2V/ds^2`` is PSD.

    :param spec: the architecture
    :param s: inputs ``(n_in, M)``
    :param theta: weights ``(n_params,)``, the MPC order (:meth:`ValueNet.mpc_parameters`)
    :return: ``V (1, M)``, ``G = dV/ds (n_in, M)``, ``HS (n_in, n_in M)``: block ``j`` is the Hessian at point ``j``
    """
    n, m = spec.n_in, s.shape[1]
    layers = _unpack(spec, theta)
    inv_scale = ca.DM(1.0 / spec.scale)
    x = (s - ca.repmat(ca.DM(spec.offset), 1, m)) * ca.repmat(inv_scale, 1, m)
    y, pre, d1s, jacs = _forward_jacobians(spec, layers, x, _dense_mtimes)
    kappa = spec.envelope
    # Backward: delta_i = dz/dh_i, the gradient, and the Hessian terms.
    w_out_t, _, p_out_t = layers[-1]
    delta = ca.repmat(w_out_t, 1, m)
    grad_y = ca.repmat(p_out_t, 1, m) if p_out_t is not None else ca.MX.zeros(n, m)
    hess_y = ca.MX.zeros(n, n * m)
    for i in range(len(layers) - 2, -1, -1):
        a, d1, jac = pre[i], d1s[i], jacs[i]
        curv = delta * _act_curvature(spec, a, d1)  # delta_i * act''(a_i), (width, M)
        weighted = _repeat_columns(curv, n) * jac
        # Row b of block j: sum_k curv_kj J_kb(j) J_ka(j) for a = 0..n-1.
        rows = [ca.sum1(_repeat_columns(weighted[:, list(range(bb, n * m, n))], n) * jac) for bb in range(n)]
        hess_y = hess_y + ca.vertcat(*rows)
        delta_pre = delta * d1
        w_t, _, p_t = layers[i]
        if p_t is not None:
            grad_y = grad_y + _dense_mtimes(p_t, delta_pre)
        delta = _dense_mtimes(w_t, delta_pre)
    grad_y = grad_y + delta  # the first layer's W_0^T delta_0 is w.r.t. the scaled input
    if spec.goal_peak:  # an affine change: the Hessian terms are unchanged
        y, grad_y = _goal_peak(spec, layers, y, grad_y, x, _dense_mtimes)
    if spec.envelope_curvature is not None:
        k, y, grad_y = _matrix_envelope(spec, x, y, grad_y)
        hess_y = hess_y - spec.sign * ca.repmat(k, 1, m)
    elif kappa > 0:
        y = y - spec.sign * 0.5 * kappa * ca.sum1(x * x)
        grad_y = grad_y - spec.sign * kappa * x
        hess_y = hess_y - spec.sign * kappa * ca.repmat(ca.DM.eye(n), 1, m)
    return _output_hessian(spec, y, grad_y, hess_y)


def _output_hessian(spec: ValueSpec, y: ca.MX, grad_y: ca.MX, hess_y: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
    # V, dV/ds and d2V/ds2 from y (1, M), its gradient (n, M) and Hessian blocks (n, n M) in the scaled input:
    # d2V/dx2 = V''(y) grad_y grad_y^T + V'(y) d2y/dx2, then to s: D (.) D with D = diag(1 / scale).
    n, m = grad_y.shape
    inv_scale = ca.DM(1.0 / spec.scale)
    v, dv, d2v = _out_derivs(spec, y)
    outer = _repeat_columns(grad_y, n) * ca.repmat(ca.reshape(grad_y, 1, n * m), n, 1)  # block j: g_j g_j^T
    hess_x = ca.repmat(_repeat_columns(d2v, n), n, 1) * outer + ca.repmat(_repeat_columns(dv, n), n, 1) * hess_y
    scale_rows = ca.repmat(inv_scale, 1, n * m)
    scale_cols = ca.repmat(ca.reshape(ca.repmat(inv_scale, 1, m), 1, n * m), n, 1)
    grad = ca.repmat(dv, n, 1) * grad_y * ca.repmat(inv_scale, 1, m)
    return v, grad, hess_x * scale_rows * scale_cols


def _forward_jacobians(spec: ValueSpec, layers: list, x: ca.MX, mtimes) -> tuple:  # type: ignore[no-untyped-def, type-arg]
    # The output y (1, M), and per hidden layer its pre-activation a_i, act'(a_i) and the Jacobian J_i = da_i/dx
    # (width_i, n M, point-major blocks): J_i = W_i diag(act'(a_(i-1))) J_(i-1) + P_i, and J_0 = W_0 at every point.
    n, m = x.shape
    h, pre, d1s, jacs = x, [], [], []
    for i, (w_t, b, p_t) in enumerate(layers[:-1]):
        a, _ = _affine(mtimes, w_t, b, p_t, h, None, x, None, m)
        jac = ca.repmat(w_t.T, 1, m) if i == 0 else mtimes(w_t.T, _repeat_columns(d1s[-1], n) * jacs[-1])
        if p_t is not None:
            jac = jac + ca.repmat(p_t.T, 1, m)
        h, d1 = _act_derivs(spec, a)
        pre.append(a)
        d1s.append(d1)
        jacs.append(jac)
    y, _ = _affine(mtimes, *layers[-1], h, None, x, None, m)
    return y, pre, d1s, jacs


def _act_curvature(spec: ValueSpec, a: ca.MX, d1: ca.MX) -> ca.MX:
    # act''(a) from the first derivative: tanh'' = -2 tanh tanh', softplus'' = sigma (1 - sigma).
    if spec.activation == "tanh":
        return -2 * _tanh(a) * d1
    return d1 * (1 - d1)
