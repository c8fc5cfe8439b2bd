"""The MPC objectives of the four modes, each written as a cost to minimise, with their Gauss-Newton curvature.

Every mode sums stage terms ``c_k(x_k, u_k)`` for ``k = 0..N-1`` and a terminal term ``c_N(x_N)``:

============  ===============================================================  ==========================================
mode          stage cost ``c_k``                                               terminal cost ``c_N``
============  ===============================================================  ==========================================
``naive``     ``-gamma^k r(x_k, u_k, ref_k)``                                  ``-gamma^N r(x_N, 0, ref_N)``
``expert``    ``e_k^T Q e_k + u_k^T R u_k`` (``e = model.tracking_error``)     ``e_N^T Q_N e_N``
``tdmpc``     ``-gamma^k r(x_k, u_k, ref_k)``                                  ``-w_T gamma^N V(x_N)`` (paper eq. 3)
``dmpc``      ``-gamma^k dt dV/dt (x_k, u_k) - w_r gamma^k r(x_k, u_k, ref_k)``  ``-w_T gamma^N V(x_N)`` (paper eq. 5)
============  ===============================================================  ==========================================

plus ``input_weight * |u_k|^2`` on every stage. ``V(x, ref) = V_theta(model.value_input(x, ref))``; ``dV/dt`` is its
Lie derivative along the nominal dynamics **and** the reference's motion,
``dV/dt = dV/dx . f(x, u) + dV/dref . (ref_{k+1} - ref_k) / dt``, since the value depends on the state through its
error w.r.t. a moving reference.

Curvature (the QP's Hessian, PSD by construction; the SQP adds ``mu * I``):

* least-squares terms ``|rho|^2`` (the expert cost, the input regulariser, and the reward when the model offers
  ``reward_residuals`` with ``reward = -|rho|^2``): Gauss-Newton ``2 J^T J``;
* the terminal value term ``c = -w_T gamma^N V``: ``g g^T`` (``"outer_product"``) or ``g g^T / (2 max(c, eps))``
  (``"gauss_newton"``, the Gauss-Newton form of ``c = (sqrt(c))^2``), ``g = grad c``;
* the dmpc stage value terms and any reward without residuals: the outer product ``g g^T`` of their gradient, or for a
  nonnegative cost term its Gauss-Newton form as above.

The exact Hessian is not used: the stage value term's Hessian needs third derivatives of the network, which the paper
found numerically unstable.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .interface import PredictionModel
from .settings import VALUE_MODES, MpcSettings
from .value import ValueSpec, casadi_value_expr

REWARD_MODES: tuple[str, ...] = ("naive", "tdmpc")
"""Modes whose cost always contains the reward (dmpc too when ``reward_weight > 0``)."""


def needs_reward(settings: MpcSettings) -> bool:
    """True if the settings put the reward into the cost."""
    return settings.mode in REWARD_MODES or (settings.mode == "dmpc" and settings.reward_weight > 0)


def check_mode(model: PredictionModel, settings: MpcSettings, value_spec: ValueSpec | None) -> None:
    """Raise ``ValueError`` if ``settings.mode`` cannot be built for this model and value."""
    if needs_reward(settings) and not model.reward_is_differentiable:
        raise ValueError(
            f"mode={settings.mode!r} (reward_weight={settings.reward_weight}) puts the reward into the cost, but this "
            f"model's reward is not differentiable (reward_is_differentiable=False); use mode 'dmpc' with "
            "reward_weight=0 or 'expert'."
        )
    if settings.mode in VALUE_MODES:
        if value_spec is None:
            raise ValueError(f"mode={settings.mode!r} needs a value: pass value_spec to the solver.")
        if value_spec.n_in != model.n_value:
            raise ValueError(f"value_spec.n_in={value_spec.n_in} differs from the model's n_value={model.n_value}.")


@dataclass
class _Terms:
    """Symbolic cost pieces of one stage: least-squares residuals and general scalar terms."""

    residuals: list[ca.SX]
    """Vectors ``rho`` contributing ``|rho|^2``."""
    scalars: list[tuple[ca.SX, str]]
    """Scalar terms ``(c, curvature)``, curvature ``"gauss_newton"`` (``c >= 0``: the sqrt form) or ``"outer_product"``."""


def _reward_terms(model: PredictionModel, x: ca.SX, u: ca.SX, ref: ca.SX, weight: ca.SX, terms: _Terms) -> None:
    rho = model.reward_residuals(x, u, ref) if hasattr(model, "reward_residuals") else None
    if rho is not None:
        terms.residuals.append(ca.sqrt(weight) * rho)
    else:
        terms.scalars.append((-weight * model.reward(x, u, ref), "gauss_newton"))


class CostBuilder:
    """Builds the stage and terminal cost functions of one mode for one model.

    All functions are SX; they take the stage's discount weight ``disc = gamma^k`` as an input so that one function
    serves every stage (and maps over them).

    :param model: the prediction model
    :param settings: the MPC settings (mode, gamma, weights, curvature option)
    :param value_spec: the value architecture (required in tdmpc and dmpc)
    """

    def __init__(self, model: PredictionModel, settings: MpcSettings, value_spec: ValueSpec | None) -> None:
        check_mode(model, settings, value_spec)
        self.model = model
        self.settings = settings
        self.value_spec = value_spec
        self.n_theta = value_spec.n_params if value_spec is not None else 0
        self.x = ca.SX.sym("x", model.nx)
        self.u = ca.SX.sym("u", model.nu)
        self.ref = ca.SX.sym("ref", model.nr)
        self.ref_next = ca.SX.sym("ref_next", model.nr)
        self.theta = ca.SX.sym("theta", self.n_theta)
        self.disc = ca.SX.sym("disc")

    # ---- the value ------------------------------------------------------------------------------------------------

    def value(self, x: ca.SX, ref: ca.SX) -> ca.SX:
        """``V_theta(value_input(x, ref))``."""
        assert self.value_spec is not None
        return casadi_value_expr(self.value_spec, self.model.value_input(x, ref), self.theta)

    def value_rate(self, x: ca.SX, u: ca.SX, ref: ca.SX, ref_next: ca.SX) -> ca.SX:
        """Lie derivative ``dV/dt`` along the nominal model and the reference's motion (a forward directional derivative)."""
        f = self.model.dynamics()(x, u)
        ref_rate = (ref_next - ref) / self.model.dt
        return ca.jtimes(self.value(x, ref), ca.vertcat(x, ref), ca.vertcat(f, ref_rate))

    def value_rate_function(self) -> ca.Function:
        """``Function([x, u, ref, ref_next, theta], [dV/dt])`` (for tests and plots)."""
        expr = self.value_rate(self.x, self.u, self.ref, self.ref_next)
        return ca.Function("dVdt", [self.x, self.u, self.ref, self.ref_next, self.theta], [expr])

    # ---- the terms ------------------------------------------------------------------------------------------------

    def _stage_terms(self) -> _Terms:
        s, m = self.settings, self.model
        x, u, ref, ref_next, disc = self.x, self.u, self.ref, self.ref_next, self.disc
        terms = _Terms([], [])
        if s.mode == "expert":
            q, r, _ = (np.asarray(w, dtype=float) for w in m.expert_weights())
            e = m.tracking_error(x, ref, (ref_next - ref) / m.dt)
            terms.residuals += [ca.sqrt(ca.DM(q)) * e, ca.sqrt(ca.DM(r)) * u]
        elif s.mode in REWARD_MODES:
            _reward_terms(m, x, u, ref, disc, terms)
        elif s.mode == "dmpc":
            terms.scalars.append((-disc * m.dt * self.value_rate(x, u, ref, ref_next), "outer_product"))
            if s.reward_weight > 0:
                _reward_terms(m, x, u, ref, s.reward_weight * disc, terms)
        if s.input_weight > 0:
            terms.residuals.append(np.sqrt(s.input_weight) * u)
        return terms

    def _terminal_terms(self) -> _Terms:
        s, m = self.settings, self.model
        x, ref, ref_prev, disc = self.x, self.ref, self.ref_next, self.disc
        terms = _Terms([], [])
        if s.mode == "expert":
            _, _, qn = (np.asarray(w, dtype=float) for w in m.expert_weights())
            # The terminal stage has no next reference: its rate is the last interval's, (ref_N - ref_{N-1}) / dt.
            e = m.tracking_error(x, ref, (ref - ref_prev) / m.dt)
            terms.residuals.append(ca.sqrt(ca.DM(qn)) * e)
        elif s.mode == "naive":
            _reward_terms(m, x, ca.DM.zeros(m.nu), ref, disc, terms)
        else:
            terms.scalars.append((-s.terminal_value_weight * disc * self.value(x, ref), s.value_curvature))
        return terms

    def _assemble(self, terms: _Terms, z: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        nz = z.shape[0]
        cost, grad, hess = ca.SX(0), ca.SX.zeros(nz), ca.SX.zeros(nz, nz)
        for rho in terms.residuals:
            jac = ca.jacobian(rho, z)
            cost += ca.sumsqr(rho)
            grad += 2 * ca.mtimes(jac.T, rho)
            hess += 2 * ca.mtimes(jac.T, jac)
        for c, curvature in terms.scalars:
            g = ca.gradient(c, z)
            cost += c
            grad += g
            if curvature == "gauss_newton":
                # c = (sqrt(c))^2 => GN Hessian 2 grad(sqrt c) grad(sqrt c)^T = g g^T / (2 c); the floor bounds it at c -> 0.
                hess += ca.mtimes(g, g.T) / (2 * ca.fmax(c, self.settings.value_curvature_floor))
            else:
                hess += ca.mtimes(g, g.T)
        return cost, grad, hess

    def stage_function(self) -> ca.Function:
        """``Function([x, u, ref, ref_next, theta, disc], [c, g (nx+nu), H (nx+nu, nx+nu)])`` of one stage.

        ``g`` is the gradient of ``c`` w.r.t. ``z = [x; u]`` and ``H`` its Gauss-Newton Hessian (PSD).
        """
        z = ca.vertcat(self.x, self.u)
        cost, grad, hess = self._assemble(self._stage_terms(), z)
        return ca.Function(
            "stage_cost",
            [self.x, self.u, self.ref, self.ref_next, self.theta, self.disc],
            [cost, grad, ca.densify(hess)],
            ["x", "u", "ref", "ref_next", "theta", "disc"],
            ["c", "g", "H"],
        )

    def terminal_function(self) -> ca.Function:
        """``Function([x, ref, ref_prev, theta, disc], [c, g (nx), H (nx, nx)])`` of the terminal stage."""
        cost, grad, hess = self._assemble(self._terminal_terms(), self.x)
        return ca.Function(
            "terminal_cost",
            [self.x, self.ref, self.ref_next, self.theta, self.disc],
            [cost, grad, ca.densify(hess)],
            ["x", "ref", "ref_prev", "theta", "disc"],
            ["c", "g", "H"],
        )
