"""The MPC objectives of the four modes, each written as a cost to minimise, with their Gauss-Newton curvature.

Every mode sums stage terms ``c_k(x_k, u_k)`` for ``k = 0..N-1`` and a terminal term ``c_N(x_N)``. The reward of
step k arrives with the state it reaches (gymnasium's convention, and the UGV env's): ``r_k = r(x_{k+1}, ., ref_{k+1})``,
discounted by ``gamma^k``. So ``R(x_j) = -gamma^(j-1) r(x_j, u_j, ref_j)`` sits on stage ``j = 1..N`` (stage 0's state is
fixed; the terminal stage has no input and passes zeros):

* ``naive``: stage ``R(x_k)``; terminal ``R(x_N)`` (the reward as stage and terminal cost);
* ``expert``: stage ``e_k^T Q e_k + u_k^T R u_k`` with ``e = model.tracking_error``; terminal ``e_N^T Q_N e_N``;
* ``tdmpc``: stage ``R(x_k)``; terminal ``R(x_N) - gamma^N V(x_N)`` (paper eq. 3);
* ``dmpc``: stage ``-gamma^k (value gained over step k) + w_r R(x_k)``; terminal ``w_r R(x_N) - gamma^N V(x_N)``
  (paper eq. 5, ``w_r`` = ``reward_weight``).

plus ``input_weight * |u_k|^2`` on every stage. ``V(x, ref) = V_theta(model.value_input(x, ref))``.

DMPC's value gain has two forms (``MpcSettings.value_stage``):

* ``"difference"`` (the default): the exact gain ``V(x_{k+1}) - V(x_k)`` along the discrete model. Summed over the
  horizon it telescopes into value terms on the nodes, ``-omega_k V(x_k)`` (:meth:`CostBuilder.node_value_weights`),
  so every node is a value term like TDMPC's terminal one;
* ``"lie"`` (the paper's): ``dt dV/dt (x_k, u_k)``, the Lie derivative along the nominal dynamics **and** the
  reference's motion, ``dV/dt = dV/dx . f(x, u) + dV/dref . (ref_{k+1} - ref_k) / dt``, since the value depends on the
  state through its error w.r.t. a moving reference.

Curvature (the QP's Hessian, PSD by construction; the SQP adds ``mu * I``):

* least-squares terms ``|rho|^2`` (the expert cost, the input regulariser, and the reward when the model offers
  ``reward_residuals`` with ``reward = -|rho|^2``): Gauss-Newton ``2 J^T J``;
* the value's node terms ``c = -omega V`` (the terminal one, and the difference stages'), by
  ``MpcSettings.value_curvature``: for the default concave value (``"auto"`` resolves to ``"hessian"``) the value's
  exact input Hessian through a generalised Gauss-Newton, ``omega J_s^T (-d^2V/ds^2) J_s``, taken at the last node and
  reused at the interior ones; otherwise ``g g^T`` (``"outer_product"``) or ``g g^T / (2 max(c, eps))``
  (``"gauss_newton"``, the Gauss-Newton form of ``c = (sqrt(c))^2``), ``g = grad c``;
* the Lie stage terms and any reward without residuals: the outer product ``g g^T`` of their gradient, or for a
  nonnegative cost term its Gauss-Newton form as above. The Lie term's exact Hessian would need third derivatives of
  the network, which the paper found numerically unstable.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .interface import ModelView, PredictionModel
from .settings import VALUE_MODES, MpcSettings
from .value import ValueSpec, casadi_value_expr, casadi_value_hessian, casadi_value_oracle

REWARD_MODES: tuple[str, ...] = ("naive", "tdmpc")
"""Modes whose cost always contains the reward (dmpc too when ``reward_weight > 0``)."""


def needs_reward(settings: MpcSettings) -> bool:
    """True if the settings put the reward into the cost."""
    return settings.mode in REWARD_MODES or (settings.mode == "dmpc" and settings.reward_weight > 0)


def value_curvature(settings: MpcSettings, value_spec: ValueSpec | None) -> str:
    """The curvature the settings ask for, with ``"auto"`` resolved: ``"hessian"`` where the value is concave."""
    if settings.value_curvature != "auto":
        return settings.value_curvature
    return "hessian" if value_spec is not None and value_spec.concave else "gauss_newton"


def check_mode(model: PredictionModel, settings: MpcSettings, value_spec: ValueSpec | None) -> None:
    """Raise ``ValueError`` if ``settings.mode`` cannot be built for this model and value, or ``TypeError`` naming the
    optional members it needs that the model lacks (Expert's cost, the Lie stage's continuous dynamics)."""
    model = ModelView(model)
    if settings.mode == "expert":
        model.require(("tracking_error", "expert_weights"), "mode='expert'")
    if settings.mode == "dmpc" and settings.value_stage == "lie":
        model.require(("dynamics",), "mode='dmpc' with value_stage='lie'")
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
        if settings.value_curvature == "hessian" and not value_spec.concave:
            raise ValueError(
                f"value_curvature='hessian' needs a concave value (architecture='icnn'), not "
                f"architecture={value_spec.architecture!r}: the value's Hessian is then indefinite; use 'gauss_newton' "
                "or 'outer_product'."
            )


@dataclass
class _Terms:
    """Symbolic cost pieces of one stage: least-squares residuals and general scalar terms."""

    residuals: list[ca.SX]
    """Vectors ``rho`` contributing ``|rho|^2``."""
    scalars: list[tuple[ca.SX, ca.SX | None, str]]
    """Scalar terms ``(c, grad or None, curvature)``; curvature ``"gauss_newton"`` (for ``c >= 0``: the sqrt form) or
    ``"outer_product"``; ``grad`` None means ``ca.gradient(c, z)``."""


def _reward_terms(model: PredictionModel, x: ca.SX, u: ca.SX, ref: ca.SX, weight: ca.SX, terms: _Terms) -> None:
    rho = ModelView(model).reward_residuals(x, u, ref)
    if rho is not None:
        terms.residuals.append(ca.sqrt(weight) * rho)
    else:
        terms.scalars.append((-weight * model.reward(x, u, ref), None, "gauss_newton"))


class CostBuilder:
    """Builds the cost pieces of one mode for one model, split where the value network enters.

    The value network is evaluated once per control step for all the stages that need it, as matrix products
    (:func:`~sb3_dvmpc.mpc.value.casadi_value_oracle`); everything else is small scalar (SX) code. So the pieces are:

    * :meth:`stage_function` / :meth:`terminal_function`: the terms without the value (reward, expert, regulariser);
    * :meth:`value_points_function`: where each stage queries the value (its input ``s`` and rate ``q = ds/dt``);
    * :meth:`value_stage_function` / :meth:`value_terminal_function`: the value terms and their derivatives from the
      oracle's ``V``, ``G = dV/ds`` and ``HQ = d^2V/ds^2 q`` by the chain rule.

    Every piece returns ``(c, g, H)``: the cost, its gradient w.r.t. the stage's ``z = [x; u]`` (``x`` at the
    terminal stage) and its PSD Gauss-Newton Hessian. Discounts enter as inputs, so one function serves every stage.

    :param model: the prediction model
    :param settings: the MPC settings (mode, gamma, weights, curvature option)
    :param value_spec: the value architecture (required in tdmpc and dmpc)
    """

    def __init__(self, model: PredictionModel, settings: MpcSettings, value_spec: ValueSpec | None) -> None:
        check_mode(model, settings, value_spec)
        self.model = ModelView(model)
        self.settings = settings
        self.value_spec = value_spec
        self.uses_value = settings.mode in VALUE_MODES
        self.curvature = value_curvature(settings, value_spec)
        """The value terms' curvature (``settings.value_curvature`` with ``"auto"`` resolved)."""
        self.n_theta = value_spec.n_params if value_spec is not None else 0
        self.x = ca.SX.sym("x", model.nx)
        self.u = ca.SX.sym("u", model.nu)
        self.ref = ca.SX.sym("ref", model.nr)
        self.ref_next = ca.SX.sym("ref_next", model.nr)
        self.theta = ca.SX.sym("theta", self.n_theta)
        self.disc = ca.SX.sym("disc")
        n_in = model.n_value
        self.v_sym = ca.SX.sym("V")
        self.g_sym = ca.SX.sym("G", n_in)
        self.hq_sym = ca.SX.sym("HQ", n_in)

    # ---- the value ------------------------------------------------------------------------------------------------

    def value(self, x: ca.SX, ref: ca.SX, theta: ca.SX | None = None) -> ca.SX:
        """``V_theta(value_input(x, ref))`` as one expression (tests, plots and the ipopt baseline)."""
        assert self.value_spec is not None
        return casadi_value_expr(self.value_spec, self.model.value_input(x, ref), self.theta if theta is None else theta)

    def value_input_rate(self, x: ca.SX, u: ca.SX, ref: ca.SX, ref_next: ca.SX) -> ca.SX:
        """``q = ds/dt`` of the value input along the nominal model and the reference's motion."""
        f = self.model.dynamics()(x, u)
        s = self.model.value_input(x, ref)
        return ca.jtimes(s, ca.vertcat(x, ref), ca.vertcat(f, (ref_next - ref) / self.model.dt))

    def value_rate(self, x: ca.SX, u: ca.SX, ref: ca.SX, ref_next: ca.SX) -> ca.SX:
        """Lie derivative ``dV/dt = dV/dx . f(x, u) + dV/dref . (ref_next - ref) / dt`` as one expression."""
        f = self.model.dynamics()(x, u)
        return ca.jtimes(self.value(x, ref), ca.vertcat(x, ref), ca.vertcat(f, (ref_next - ref) / self.model.dt))

    def value_rate_function(self) -> ca.Function:
        """``Function([x, u, ref, ref_next, theta], [dV/dt])`` (for tests and plots)."""
        expr = self.value_rate(self.x, self.u, self.ref, self.ref_next)
        return ca.Function("dVdt", [self.x, self.u, self.ref, self.ref_next, self.theta], [expr])

    def value_points_function(self) -> ca.Function:
        """``Function([x, u, ref, ref_next], [s, q])``: a stage's value input and its rate (for the oracle)."""
        s = self.model.value_input(self.x, self.ref)
        q = self.value_input_rate(self.x, self.u, self.ref, self.ref_next)
        return ca.Function("value_points", [self.x, self.u, self.ref, self.ref_next], [s, q])

    def value_oracle(self, s: ca.MX, theta: ca.MX, q: ca.MX | None) -> tuple[ca.MX, ca.MX, ca.MX | None]:
        """``V``, ``G``, ``HQ`` of input columns ``s (n_value, M)`` (see :func:`casadi_value_oracle`)."""
        assert self.value_spec is not None
        return casadi_value_oracle(self.value_spec, s, theta, q)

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
        elif s.mode == "dmpc" and s.reward_weight > 0:
            _reward_terms(m, x, u, ref, s.reward_weight * disc, terms)
        if s.input_weight > 0:
            terms.residuals.append(np.sqrt(s.input_weight) * u)
        return terms

    def _terminal_terms(self) -> _Terms:
        s, m = self.settings, self.model
        x, ref, ref_prev, disc = self.x, self.ref, self.ref_next, self.disc
        terms = _Terms([], [])
        u0 = ca.DM.zeros(m.nu)
        if s.mode == "expert":
            _, _, qn = (np.asarray(w, dtype=float) for w in m.expert_weights())
            # The terminal stage has no next reference: its rate is the last interval's, (ref_N - ref_{N-1}) / dt.
            e = m.tracking_error(x, ref, (ref - ref_prev) / m.dt)
            terms.residuals.append(ca.sqrt(ca.DM(qn)) * e)
        elif s.mode in REWARD_MODES:
            _reward_terms(m, x, u0, ref, disc, terms)
        elif s.mode == "dmpc" and s.reward_weight > 0:
            _reward_terms(m, x, u0, ref, s.reward_weight * disc, terms)
        return terms

    def _assemble(self, terms: _Terms, z: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        nz = z.shape[0]
        cost, grad, hess = ca.SX(0), ca.SX.zeros(nz), ca.SX.zeros(nz, nz)
        for rho in terms.residuals:
            jac = ca.jacobian(rho, z)
            cost += ca.sumsqr(rho)
            grad += 2 * ca.mtimes(jac.T, rho)
            hess += 2 * ca.mtimes(jac.T, jac)
        for c, g, curvature in terms.scalars:
            g = ca.gradient(c, z) if g is None else g
            cost += c
            grad += g
            if curvature == "gauss_newton":
                # c = (sqrt(c))^2 => GN Hessian 2 grad(sqrt c) grad(sqrt c)^T = g g^T / (2 c); the floor bounds it at c -> 0.
                hess += ca.mtimes(g, g.T) / (2 * ca.fmax(c, self.settings.value_curvature_floor))
            else:
                hess += ca.mtimes(g, g.T)
        return cost, grad, ca.densify(hess)

    def stage_function(self) -> ca.Function:
        """``Function([x, u, ref, ref_next, disc], [c, g (nx+nu), H (nx+nu, nx+nu)])``: a stage's terms without the
        value; ``disc`` is the stage's reward discount (``gamma^(k-1)``, 0 at stage 0)."""
        z = ca.vertcat(self.x, self.u)
        cost, grad, hess = self._assemble(self._stage_terms(), z)
        return ca.Function(
            "stage_cost",
            [self.x, self.u, self.ref, self.ref_next, self.disc],
            [cost, grad, hess],
            ["x", "u", "ref", "ref_next", "disc"],
            ["c", "g", "H"],
        )

    def terminal_function(self) -> ca.Function:
        """``Function([x, ref, ref_prev, disc], [c, g (nx), H (nx, nx)])``: the terminal terms without the value;
        ``disc`` is the reward discount ``gamma^(N-1)``."""
        cost, grad, hess = self._assemble(self._terminal_terms(), self.x)
        return ca.Function(
            "terminal_cost",
            [self.x, self.ref, self.ref_next, self.disc],
            [cost, grad, hess],
            ["x", "ref", "ref_prev", "disc"],
            ["c", "g", "H"],
        )

    def value_stage_function(self) -> ca.Function:
        """dmpc: ``Function([x, u, ref, ref_next, disc, G, HQ], [c, g, H])`` of ``c = -disc dt G . q(z)`` with
        ``disc = gamma^k``, ``G = dV/ds`` and ``HQ = d^2V/ds^2 q`` at the stage's value input (from the oracle).

        ``dc/dz = -disc dt (J_s^T HQ + J_q^T G)`` by the chain rule (``J_s = ds/dz``, ``J_q = dq/dz``); the curvature
        is the outer product of that gradient.
        """
        m = self.model
        x, u, ref, ref_next, disc, g_v, hq = self.x, self.u, self.ref, self.ref_next, self.disc, self.g_sym, self.hq_sym
        z = ca.vertcat(x, u)
        s = m.value_input(x, ref)
        q = self.value_input_rate(x, u, ref, ref_next)
        scale = -disc * m.dt
        c = scale * ca.dot(g_v, q)
        g = scale * (ca.mtimes(ca.jacobian(s, z).T, hq) + ca.gradient(ca.dot(g_v, q), z))
        cost, grad, hess = self._assemble(_Terms([], [(c, g, "outer_product")]), z)
        return ca.Function(
            "value_stage_cost",
            [x, u, ref, ref_next, disc, g_v, hq],
            [cost, grad, hess],
            ["x", "u", "ref", "ref_next", "disc", "G", "HQ"],
            ["c", "g", "H"],
        )

    @property
    def difference_stages(self) -> bool:
        """True if the dmpc stage terms are the exact value differences (``value_stage="difference"``)."""
        return self.settings.mode == "dmpc" and self.settings.value_stage == "difference"

    def node_value_weights(self, horizon: int) -> np.ndarray:
        """``omega (N+1,)``: the value enters node ``k`` as ``-omega_k V(x_k)`` (besides the Lie stage terms).

        TDMPC and the Lie form weigh the last node only, ``gamma^N``. The difference form sums
        ``-gamma^k (V_(k+1) - V_k)`` over the stages: ``omega_0 = -1`` (a constant, ``x_0`` is fixed),
        ``omega_k = (1 - gamma) gamma^(k-1)`` for ``k = 1..N-1`` and ``omega_N = gamma^(N-1) + gamma^N``.
        """
        s, n = self.settings, horizon
        omega = np.zeros(n + 1)
        if not self.uses_value:
            return omega
        omega[n] = s.gamma**n
        if self.difference_stages:
            omega[0] -= 1.0
            omega[1:n] += (1 - s.gamma) * s.gamma ** np.arange(n - 1)
            omega[n] += s.gamma ** (n - 1)
        return omega

    def value_terminal_function(self) -> ca.Function:
        """``Function([x, ref, disc, V, G, HS], [c, g, H])`` of ``c = -disc V`` at a node (the terminal one: ``disc =
        gamma^N``, see :meth:`node_value_weights`); the curvature follows :attr:`curvature`, and
        ``"hessian"`` reads the value's input Hessian ``HS = d^2V/ds^2 (n_value, n_value)`` (otherwise unused)."""
        m = self.model
        x, ref, disc, v, g_v = self.x, self.ref, self.disc, self.v_sym, self.g_sym
        hs = ca.SX.sym("HS", m.n_value, m.n_value)
        jac = ca.jacobian(m.value_input(x, ref), x)
        c = -disc * v
        g = -disc * ca.mtimes(jac.T, g_v)
        if self.curvature == "hessian":
            # Generalised Gauss-Newton: the value's own curvature through the input map (its second derivative dropped).
            cost, grad, hess = c, g, ca.densify(-disc * ca.mtimes([jac.T, (hs + hs.T) / 2, jac]))
        else:
            cost, grad, hess = self._assemble(_Terms([], [(c, g, self.curvature)]), x)
        return ca.Function(
            "value_terminal_cost",
            [x, ref, disc, v, g_v, hs],
            [cost, grad, hess],
            ["x", "ref", "disc", "V", "G", "HS"],
            ["c", "g", "H"],
        )

    def value_hessian_oracle(self, s: ca.MX, theta: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
        """``V (1, M)``, ``G (n_value, M)`` and ``d^2V/ds^2`` of input columns ``s (n_value, M)`` as
        ``(n_value, n_value M)``, block ``j`` the Hessian at point ``j`` (see :func:`casadi_value_hessian`)."""
        assert self.value_spec is not None
        return casadi_value_hessian(self.value_spec, s, theta)

    # ---- the whole objective, for checks and the NLP baseline ----------------------------------------------------

    def objective(self, xs: ca.MX | ca.SX, us: ca.MX | ca.SX, ref: ca.MX | ca.SX, theta: ca.MX | ca.SX) -> ca.MX | ca.SX:
        """The exact objective of a plan: states ``(nx, N+1)``, inputs ``(nu, N)``, references ``(nr, N+1)``.

        The same cost the SQP minimises (its Gauss-Newton QP approximates this), written as one expression.
        """
        s, m = self.settings, self.model
        n = us.shape[1]
        gamma = s.gamma
        stage = self.stage_function()
        term = self.terminal_function()
        total = 0
        for k in range(n):
            rdisc = gamma ** (k - 1) if k > 0 else 0.0
            total += stage(xs[:, k], us[:, k], ref[:, k], ref[:, k + 1], rdisc)[0]
        total += term(xs[:, n], ref[:, n], ref[:, n - 1], gamma ** (n - 1))[0]
        if self.uses_value:
            assert self.value_spec is not None
            values = [casadi_value_expr(self.value_spec, m.value_input(xs[:, k], ref[:, k]), theta) for k in range(n + 1)]
            if self.difference_stages:
                for k in range(n):
                    total += -(gamma**k) * (values[k + 1] - values[k])
            elif s.mode == "dmpc":
                rate = ca.Function(
                    "rate",
                    [self.x, self.u, self.ref, self.ref_next, self.theta],
                    [self.value_rate(self.x, self.u, self.ref, self.ref_next)],
                )
                for k in range(n):
                    total += -(gamma**k) * m.dt * rate(xs[:, k], us[:, k], ref[:, k], ref[:, k + 1], theta)
            total += -(gamma**n) * values[n]
        return total
