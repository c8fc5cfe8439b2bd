"""Options of the MPC actor, validated at construction (``dataclasses.replace`` re-validates)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

MODES: tuple[str, ...] = ("naive", "expert", "tdmpc", "dmpc")
"""The objectives (see :mod:`sb3_dvmpc.mpc.costs`)."""
VALUE_MODES: tuple[str, ...] = ("tdmpc", "dmpc")
"""Modes whose cost contains the learned value."""
QP_SOLVERS: tuple[str, ...] = ("hpipm", "qpoases")
"""CasADi ``conic`` plugins offered for the SQP's QPs: ``hpipm`` (the default) exploits the OCP's stage structure;
``qpoases`` (active set) is the paper's solver and the reference the tests compare with."""
VALUE_CURVATURES: tuple[str, ...] = ("auto", "gauss_newton", "outer_product", "hessian")
"""How the QP approximates the Hessian of a node's value term ``c = -omega V(s(x))`` (the terminal one, and with
``value_stage="difference"`` every node's).

``"outer_product"``: ``g g^T`` with ``g = grad c``; ``"gauss_newton"``: the Gauss-Newton form of the least-squares
rewrite ``c = (sqrt(c))^2``, i.e. ``g g^T / (2 max(c, value_curvature_floor))``. Both are PSD and rank one; the second
stays scale-consistent (it does not grow with the square of the value's magnitude). ``"hessian"``: the generalised
Gauss-Newton ``omega_k J_s(x_k)^T (-d^2V/ds^2) J_s(x_k)`` with the value's exact input Hessian at the last node, PSD
only where ``V`` is concave, so it needs the input-convex value (``architecture="icnn"``); it gives every direction of
the state the value's own curvature. The interior nodes (difference stages, weights ``(1 - gamma) gamma^(k-1)``)
reuse the last node's Hessian through their own input map: the Hessian moves the SQP's steps, not its fixed point, and
an exact Hessian at every node costs one more forward Jacobian per node. ``"auto"``: ``"hessian"`` for a concave
value, ``"gauss_newton"`` otherwise."""


VALUE_STAGES: tuple[str, ...] = ("lie", "difference")
"""The dmpc stage term ``-gamma^k * (value gained over step k)``: ``"lie"`` is the paper's first-order form
``dt dV/dt (x_k, u_k)``; ``"difference"`` the exact gain ``V(x_(k+1)) - V(x_k)`` along the discrete model."""


@dataclass(frozen=True)
class MpcSettings:
    """Options of :class:`~sb3_dvmpc.mpc.sqp.MpcSolver` (the OCP, the SQP and the QP solver)."""

    mode: str = "tdmpc"
    """Objective, one of ``MODES``: ``naive`` (reward as stage and terminal cost), ``expert`` (the model's hand-tuned
    diagonal quadratic cost), ``tdmpc`` (reward stage cost + terminal value, paper eq. 3), ``dmpc`` (the value's gain
    over each step as stage cost + terminal value, paper eq. 5; see ``value_stage``)."""
    horizon: int = 20
    """Number of shooting intervals N, 1 <= N <= the model's ``max_horizon``. 20 is the classical controllers' default;
    the learned policy plans over :data:`~sb3_dvmpc.policies.DEFAULT_HORIZON` unless given one."""
    qp_solver: str = "hpipm"
    """CasADi conic plugin, one of ``QP_SOLVERS``. ``hpipm`` is the default: its Riccati recursion makes a QP's cost
    grow linearly in N; ``qpoases`` is the paper's solver."""
    qp_options: Mapping[str, Any] = field(default_factory=dict)
    """Extra plugin options merged over this package's defaults for the chosen solver (e.g. ``{"hpipm": {...}}``)."""
    sqp_iterations: int = 1
    """SQP iterations (QPs) per control step from a warm start; 1 is the real-time iteration."""
    cold_start_iterations: int = 3
    """SQP iterations when there is no usable warm start (episode start, unrelated observation, after a failure)."""
    mu: float = 1e-3
    """Levenberg-Marquardt damping added to the Gauss-Newton Hessian, ``mu * I``; > 0 keeps the QP strictly convex."""
    gamma: float = 0.98
    """Discount of the stage and terminal terms (``gamma^k``) in the reward and value modes, in (0, 1]."""
    value_stage: str = "difference"
    """dmpc only: the value's stage term, one of ``VALUE_STAGES``. The paper's Lie derivative is linear in the inputs
    (the accelerations enter ``dV/dt`` only through ``f``), and for a curved value it overstates the gain of a step by
    ``-dt^2 / 2 f^T (d^2V/ds^2) f``, which rewards fast motion as such. The exact difference has neither bias: summed
    over the horizon it telescopes into value terms on the nodes, ``-(1 - gamma) gamma^(k-1) V(x_k)`` on
    ``k = 1..N-1`` and ``-(gamma^(N-1) + gamma^N) V(x_N)`` on the last, each as curved as the value is."""
    reward_weight: float = 0.0
    """dmpc only: weight of ``-reward`` added as a stage cost beside the value terms (0 is the paper's DMPC)."""
    value_curvature: str = "auto"
    """Hessian approximation of the value's node terms, one of ``VALUE_CURVATURES``."""
    value_curvature_floor: float = 0.05
    """Floor ``eps`` in ``max(c, eps)`` of the Gauss-Newton value curvature, > 0 (bounds the curvature near V = 0)."""
    input_damping: float = 0.0
    """Extra Levenberg-Marquardt damping on every stage's input (added to ``mu`` there), in every mode, >= 0.

    It changes the QP's Hessian only, not the objective or the SQP's fixed point, but it does change the RTI closed
    loop, whose one step per sample it damps. In tdmpc and dmpc the terminal value gives the tail inputs almost no
    curvature: undamped, their RTI step can jump between the input bounds at every sample, which costs HPIPM
    interior-point iterations (``benchmarks/mpc_speed.py``, rows "damp"). Off by default, since it changes the closed
    loop of every mode, the classical controllers' included."""
    input_weight: float = 0.0
    """Optional regulariser ``input_weight * |u_k|^2`` on every stage's input in every mode, >= 0 (e.g. to anchor
    DMPC on sparse rewards)."""
    warm_start_tolerance: float = 0.2
    """A warm start is reused only if the shifted previous plan's state 1 is within this max-norm distance (state
    units: m, rad, m/s, rad/s) of the new initial state; otherwise the solver cold-starts. The default lies above
    the per-step model mismatch of the UGV's closed loops, so that they keep every warm start, and below the errors
    of an unrelated observation (tenths of metres or radians), which cold-starts."""
    blas_threads: int | None = 1
    """Threads of CasADi's bundled OpenBLAS, the kernel of the value network's dense products, or ``None`` to leave
    them to the environment. OpenBLAS reads its thread count (``OPENBLAS_NUM_THREADS``) once, when CasADi first loads
    it, so the first solver built sets it (:func:`~sb3_dvmpc.mpc.value.limit_blas_threads`) and a later one cannot
    change it; a variable the user has set is kept. Threads do not pay on products this small (64 x 64 by 64 x a few
    hundred), and they stall the control step whenever the other cores are busy, as they are while training."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"MpcSettings.mode={self.mode!r} is not allowed; allowed: {MODES}.")
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(f"MpcSettings.qp_solver={self.qp_solver!r} is not allowed; allowed: {QP_SOLVERS}.")
        if self.value_curvature not in VALUE_CURVATURES:
            raise ValueError(
                f"MpcSettings.value_curvature={self.value_curvature!r} is not allowed; allowed: {VALUE_CURVATURES}."
            )
        if self.value_stage not in VALUE_STAGES:
            raise ValueError(f"MpcSettings.value_stage={self.value_stage!r} is not allowed; allowed: {VALUE_STAGES}.")
        if not isinstance(self.qp_options, Mapping):
            raise ValueError(f"MpcSettings.qp_options={self.qp_options!r} must be a mapping of plugin options.")
        ints = {"horizon": 1, "sqp_iterations": 1, "cold_start_iterations": 1}
        for name, low in ints.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"MpcSettings.{name}={value!r} must be an int >= {low}.")
        positive = ("mu", "value_curvature_floor", "warm_start_tolerance")
        nonnegative = ("reward_weight", "input_weight", "input_damping")
        for name in (*positive, *nonnegative):
            value = getattr(self, name)
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if not ok or (name in positive and value <= 0) or (name in nonnegative and value < 0):
                bound = "> 0" if name in positive else ">= 0"
                raise ValueError(f"MpcSettings.{name}={value!r} must be a finite number {bound}.")
        threads = self.blas_threads
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ValueError(f"MpcSettings.blas_threads={threads!r} must be None or an int >= 1.")
        if not (isinstance(self.gamma, (int, float)) and 0 < self.gamma <= 1):
            raise ValueError(f"MpcSettings.gamma={self.gamma!r} must be in (0, 1].")
