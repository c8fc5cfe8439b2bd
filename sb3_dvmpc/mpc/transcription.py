"""The transcription of the MPC's optimal control problem into the CasADi functions that the RTI-SQP calls.

The OCP is multiple shooting on the model's own discretisation ``F(x, u, p) = model.parametric_dynamics()`` (the MPC
has no integrator: the model shares its integrator with its simulator; ``p`` holds the model's identified parameters,
empty when it declares none, so that new values are numbers passed in, never a rebuild), over the interleaved primal
``w = [x0 u0 x1 u1 ... xN]`` (``nw = N (nx + nu) + nx``), the stage-wise order that HPIPM's Riccati recursion reads,
with the box bounds of ``model.bounds()`` on every stage.

* :func:`build_qp_data_function`: the Gauss-Newton QP of one mode at a linearisation point. Its scalar (SX) part
  linearises the dynamics and the costs without the value network (:class:`~sb3_dvmpc.mpc.costs.CostBuilder`) and
  assembles the QP; its matrix (MX) part evaluates the value network once for every stage that needs it (a batched
  "oracle": value, gradient and, as the mode needs, Hessian-vector products or the input Hessian), since one matrix
  product per layer over all query points costs far less than a scalar graph per stage.
* :func:`build_step_function`: one whole SQP iteration (the QP data, the ``conic`` solve, the new iterate, what the
  caller checks, and the env action) as one function, so that a control step is one call.
* :func:`build_prepare_function`: the start of a control step (observation split, warm-start shift and check, cold
  guess) as one function.
* :func:`build_rollout_function` and :func:`variable_bounds`: the cold guess of a fallback, and the bounds.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from .costs import CostBuilder
from .interface import ModelView, PredictionModel
from .settings import MpcSettings
from .value import ValueSpec

_QP_DEFAULTS: dict[str, dict[str, Any]] = {
    # Finite "infinity": HPIPM misbehaves with CasADi's 1e8 default (max-iteration failures).
    # "speed_abs" computes no residuals and stops on the duality measure: at 1e-12, from a small initial barrier
    # mu0 = 1e-3, it needs fewer interior-point iterations than "speed" on these QPs and stays close to a "robust"
    # solve on the ill-conditioned tail inputs, which a looser measure moves visibly. The caller's violation check
    # still rejects an inaccurate step.
    "hpipm": {"inf": 1e4, "hpipm": {"mode": "speed_abs", "mu0": 1e-3, "res_m_max": 1e-12, "iter_max": 100}},
    # enableEqualities keeps the gap equalities always active; as ordinary constraints qpOASES is far slower on them.
    "qpoases": {"enableEqualities": True, "printLevel": "none", "sparse": True, "schur": False},
}


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def qp_options(model: PredictionModel, settings: MpcSettings) -> dict[str, Any]:
    """The ``conic`` options of ``settings.qp_solver``: this package's defaults with ``settings.qp_options`` merged
    over them, and for HPIPM the stage layout of the step function's QP (``dx0`` eliminated)."""
    opts = _merge(_QP_DEFAULTS[settings.qp_solver], dict(settings.qp_options))
    # A plugin error inside the fused function makes CasADi print the whole QP (hundreds of lines) to stdout, and
    # its status is not visible through the fused call anyway: the step is judged by the caller's checks instead
    # (finite, and within tolerance of every constraint; an infeasible QP's answer cannot pass the latter).
    opts.update({"error_on_fail": False, "print_time": False})
    if settings.qp_solver == "hpipm":
        n = settings.horizon
        # Stage 0 has no state variables: the step function eliminates dx0 = 0.
        opts.update({"N": n, "nx": [0] + [model.nx] * n, "nu": [model.nu] * n + [0], "ng": [0] * (n + 1)})
    return opts


def variable_bounds(model: PredictionModel, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds ``(lb, ub)``, each ``(nw,)``, on the interleaved primal ``w = [x0 u0 x1 u1 ... xN]``.

    ``model.bounds()`` repeated on every stage; ``x0``'s entries are included (the SQP fixes ``x0`` itself).

    :raises ValueError: if a bound is infinite (QP solvers misbehave with infinite bounds)
    """
    x_lb, x_ub, u_lb, u_ub = (np.asarray(b, dtype=float) for b in model.bounds())
    lb = np.concatenate([np.tile(np.concatenate([x_lb, u_lb]), horizon), x_lb])
    ub = np.concatenate([np.tile(np.concatenate([x_ub, u_ub]), horizon), x_ub])
    if not (np.all(np.isfinite(lb)) and np.all(np.isfinite(ub))):
        raise ValueError("model.bounds() must be finite (QP solvers misbehave with infinite bounds; use e.g. 1e4).")
    return lb, ub


# ---- the QP data ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Point:
    """The scalar symbols of a linearisation point: the function's inputs and their per-stage slices."""

    w: ca.SX  # (nw,)
    x0: ca.SX  # (nx,)
    ref: ca.SX  # (nr, N+1)
    p: ca.SX  # (n_p,) the model's parameters
    xs: list[ca.SX]  # N+1 states (nx,) of the point
    us: list[ca.SX]  # N inputs (nu,)
    refs: list[ca.SX]  # N+1 references (nr,)


def _point(model: PredictionModel, n: int, eliminate_x0: bool) -> _Point:
    nx, nz = model.nx, model.nx + model.nu
    w, x0, ref = ca.SX.sym("w", n * nz + nx), ca.SX.sym("x0", nx), ca.SX.sym("ref", model.nr, n + 1)
    params = ca.SX.sym("p", len(ModelView(model).model_parameters))
    # With dx0 eliminated the point's first state is x0 itself: the QP then starts from the measured state.
    w_lin = ca.vertcat(x0, w[nx:]) if eliminate_x0 else w
    xs = [w_lin[k * nz : k * nz + nx] for k in range(n)] + [w_lin[n * nz :]]
    us = [w_lin[k * nz + nx : (k + 1) * nz] for k in range(n)]
    return _Point(w, x0, ref, params, xs, us, [ref[:, k] for k in range(n + 1)])


class _ValueTerms:
    """Where one mode's value enters its QP, and its terms there from the oracle's outputs (SX inputs).

    The oracle's outputs are ``V (1, M)``, ``G = dV/ds (nv, M)``, ``HQ = d^2V/ds^2 q (nv, M)`` at ``M = n_cols``
    query points (every node in dmpc, the last in tdmpc, none otherwise) and ``HS (nv, nv)``, the value's input
    Hessian at the last node, with the ``"hessian"`` curvature only (``(nv, 0)`` otherwise).
    """

    def __init__(self, costs: CostBuilder) -> None:
        s, n, nv = costs.settings, costs.settings.horizon, costs.model.n_value
        self.costs = costs
        self.used = costs.uses_value
        self.dmpc = s.mode == "dmpc"
        self.lie = self.dmpc and not costs.difference_stages  # the Lie stage terms need Hessian-vector products
        self.n_cols = (n + 1 if self.dmpc else 1) if self.used else 0
        self.exact = self.used and costs.curvature == "hessian"
        self.v, self.g, self.hq = (ca.SX.sym(name, rows, self.n_cols) for name, rows in (("V", 1), ("G", nv), ("HQ", nv)))
        self.hs = ca.SX.sym("HS", nv, nv if self.exact else 0)
        # "hessian": the last node's input Hessian serves every node that has a value term.
        self._node_hessian = self.hs if self.exact else ca.SX(nv, nv)
        self._omega = costs.node_value_weights(n)  # the value's weight on every node
        self._node = costs.value_terminal_function() if self.used else None
        self._stage = costs.value_stage_function() if self.lie else None

    @property
    def symbols(self) -> list[ca.SX]:
        """The oracle's outputs as inputs of the scalar part: ``[V, G, HQ, HS]``."""
        return [self.v, self.g, self.hq, self.hs]

    def at(self, p: _Point, k: int) -> tuple[ca.SX, ca.SX, ca.SX] | None:
        """``(c, g, H)`` of the value on stage ``k`` in the stage's variables, or None where it has no term there."""
        nx, nu, n = self.costs.model.nx, self.costs.model.nu, len(p.us)
        if not self.used:
            return None
        if k == n:
            return self._node(p.xs[n], p.refs[n], self._omega[n], self.v[:, -1], self.g[:, -1], self._node_hessian)
        if self.lie:
            args = (p.xs[k], p.us[k], p.refs[k], p.refs[k + 1], self.costs.settings.gamma**k, self.g[:, k], self.hq[:, k])
            return self._stage(*args)
        if not self.dmpc:
            return None
        c, g, h = self._node(p.xs[k], p.refs[k], self._omega[k], self.v[:, k], self.g[:, k], self._node_hessian)
        h = h if k > 0 else ca.SX(nx, nx)  # node 0's term +V(x_0) is concave, but x_0 is fixed: no curvature
        return c, ca.vertcat(g, ca.SX(nu, 1)), ca.diagcat(h, ca.SX(nu, nu))


def _objective_blocks(costs: CostBuilder, value: _ValueTerms, p: _Point) -> tuple[ca.SX, list[ca.SX], list[ca.SX]]:
    """The objective at ``p`` and, per stage, its gradient ``(nx+nu,)`` (``(nx,)`` at stage N) and PSD Hessian."""
    s, n = costs.settings, costs.settings.horizon
    stage, term = costs.stage_function(), costs.terminal_function()
    cost, g_blocks, h_blocks = 0, [], []
    for k in range(n + 1):
        rdisc = s.gamma ** (k - 1) if k > 0 else 0.0  # the reward of step k-1 sits on x_k
        if k < n:
            c, g, h = stage(p.xs[k], p.us[k], p.refs[k], p.refs[k + 1], rdisc)
        else:
            c, g, h = term(p.xs[n], p.refs[n], p.refs[n - 1], rdisc)
        terms = value.at(p, k)
        if terms is not None:
            c, g, h = c + terms[0], g + terms[1], h + terms[2]
        cost += c
        g_blocks.append(g)
        h_blocks.append(h)
    return cost, g_blocks, h_blocks


def _linearised_dynamics(model: PredictionModel, p: _Point) -> tuple[list[ca.SX], list[ca.SX]]:
    """Per stage ``k < N``: the Jacobian ``[A_k B_k] (nx, nx+nu)`` of ``F`` and the gap ``F(x_k, u_k, p) - x_(k+1)``."""
    f_d = ModelView(model).parametric_dynamics()
    jacobians, gaps = [], []
    for x, u, x_next in zip(p.xs[:-1], p.us, p.xs[1:], strict=True):
        f = f_d(x, u, p.p)
        jacobians.append(ca.densify(ca.jacobian(f, ca.vertcat(x, u))))
        gaps.append(f - x_next)
    return jacobians, gaps


def _hessian(h_blocks: list[ca.SX], model: PredictionModel, settings: MpcSettings, first: int) -> ca.SX:
    """The block-diagonal Hessian plus the Levenberg-Marquardt damping (``mu``, and ``input_damping`` on inputs)."""
    n, nx, nz = settings.horizon, model.nx, model.nx + model.nu
    damp = np.full(n * nz + nx, settings.mu)
    for k in range(n):
        damp[k * nz + nx : (k + 1) * nz] += settings.input_damping
    return ca.diagcat(*h_blocks) + ca.diag(ca.DM(damp[first:]))


def _gap_matrix(jacobians: list[ca.SX], model: PredictionModel, first: int) -> ca.SX:
    """The rows ``A_k dx_k + B_k du_k - dx_(k+1)`` in HPIPM's block layout, stage 0's from column ``first``."""
    n, nx, nu = len(jacobians), model.nx, model.nu
    nz = nx + nu
    rows = []
    for k, jac in enumerate(jacobians):
        blocks = [ca.SX(nx, nz - first)] + [ca.SX(nx, nz) for _ in range(n - 1)] + [ca.SX(nx, nx)]
        blocks[k] = jac[:, first:] if k == 0 else jac
        blocks[k + 1] = ca.horzcat(-ca.SX.eye(nx), ca.SX(nx, nu)) if k + 1 < n else -ca.SX.eye(nx)
        rows.append(ca.horzcat(*blocks))
    return ca.vertcat(*rows)


def _step_bounds(model: PredictionModel, p: _Point, eliminate_x0: bool) -> tuple[ca.SX, ca.SX]:
    """Bounds on the step ``dw``: the box bounds less the point, and ``dx0 = x0 - w[:nx]`` unless eliminated."""
    nx = model.nx
    lb, ub = variable_bounds(model, len(p.us))
    lower, upper = ca.DM(lb[nx:]) - p.w[nx:], ca.DM(ub[nx:]) - p.w[nx:]
    if eliminate_x0:
        return lower, upper
    return ca.vertcat(p.x0 - p.w[:nx], lower), ca.vertcat(p.x0 - p.w[:nx], upper)


def _assembly_function(costs: CostBuilder, value: _ValueTerms, eliminate_x0: bool) -> ca.Function:
    """The scalar part: ``Function([w, x0, ref, p, V, G, HQ, HS], [h, g, a, gap, lbx, ubx, cost])``."""
    m, s = costs.model, costs.settings
    p = _point(m, s.horizon, eliminate_x0)
    first = m.nx if eliminate_x0 else 0  # the first QP variable
    cost, g_blocks, h_blocks = _objective_blocks(costs, value, p)
    if eliminate_x0:  # x0 is fixed: only the input block of stage 0 is a QP variable
        g_blocks[0], h_blocks[0] = g_blocks[0][first:], h_blocks[0][first:, first:]
    jacobians, gaps = _linearised_dynamics(m, p)
    lbx, ubx = _step_bounds(m, p, eliminate_x0)
    outs = [_hessian(h_blocks, m, s, first), ca.vertcat(*g_blocks), _gap_matrix(jacobians, m, first), ca.vertcat(*gaps)]
    return ca.Function("sqp_qp_data", [p.w, p.x0, p.ref, p.p, *value.symbols], [*outs, lbx, ubx, cost])


def _value_points_function(costs: CostBuilder, value: _ValueTerms, eliminate_x0: bool) -> ca.Function:
    """``Function([w, x0, ref], [S (nv, M), Q (nv, M or 0)])``: the value inputs at the query points and, for the Lie
    stage, their rates."""
    m, n = costs.model, costs.settings.horizon
    p = _point(m, n, eliminate_x0)
    last = m.value_input(p.xs[n], p.refs[n])
    if value.lie:  # the rates along the continuous dynamics, which only the Lie stage terms read
        points = costs.value_points_function()
        cols = [points(p.xs[k], p.us[k], p.refs[k], p.refs[k + 1]) for k in range(n)]
        s_cols = ca.horzcat(*[c[0] for c in cols], last)
        q_cols = ca.horzcat(*[c[1] for c in cols], ca.SX.zeros(m.n_value, 1))
    elif value.dmpc:
        s_cols = ca.horzcat(*[m.value_input(p.xs[k], p.refs[k]) for k in range(n)], last)
        q_cols = ca.SX.zeros(m.n_value, 0)
    else:
        s_cols, q_cols = last, ca.SX.zeros(m.n_value, 0)
    return ca.Function("value_points", [p.w, p.x0, p.ref], [s_cols, q_cols])


def _value_oracle(
    costs: CostBuilder, value: _ValueTerms, eliminate_x0: bool, w: ca.MX, x0: ca.MX, ref: ca.MX, theta: ca.MX
) -> list[ca.MX]:
    """The matrix part: the value network's ``[V, G, HQ, HS]`` (see :class:`_ValueTerms`) at the query points of ``w``."""
    nv = costs.model.n_value
    empty = ca.MX(nv, 0)
    if not value.used:
        return [ca.MX(1, 0), empty, empty, empty]
    s_m, q_m = _value_points_function(costs, value, eliminate_x0)(w, x0, ref)
    if value.exact and value.n_cols == 1:
        v_m, g_m, hs_m = costs.value_hessian_oracle(s_m, theta)
        return [v_m, g_m, empty, hs_m]
    v_m, g_m, hq_m = costs.value_oracle(s_m, theta, q_m if value.lie else None)
    hs_m = costs.value_hessian_oracle(s_m[:, -1], theta)[2] if value.exact else empty  # the last node's only
    return [v_m, g_m, ca.MX.zeros(nv, value.n_cols) if hq_m is None else hq_m, hs_m]


def build_qp_data_function(
    model: PredictionModel, settings: MpcSettings, value_spec: ValueSpec | None, eliminate_x0: bool = False
) -> ca.Function:
    """The Gauss-Newton QP of ``settings.mode`` at a linearisation point.

    ``Function([w, x0, ref, theta, p], [h, g, a, gap, lbx, ubx, cost])``: the QP in the step ``dw`` is
    ``min 1/2 dw' h dw + g' dw`` s.t. ``a dw = -gap`` and ``lbx <= dw <= ubx``; ``cost`` is the objective at ``w``;
    ``ref`` holds the references as columns ``(nr, N+1)``, ``theta`` the value weights, ``p`` the model's parameters
    (``(0,)`` when it declares none). The state part of the first
    stage is fixed by ``dx0 = x0 - w[:nx]``. With ``eliminate_x0`` the point's first state is ``x0`` itself and the QP
    is in ``dw[nx:]`` only (the step function's form: HPIPM then has no zero-width bounds on stage 0).
    """
    costs = CostBuilder(model, settings, value_spec)
    value = _ValueTerms(costs)
    assemble = _assembly_function(costs, value, eliminate_x0)
    n, nx = settings.horizon, model.nx
    w, x0 = ca.MX.sym("w", n * (nx + model.nu) + nx), ca.MX.sym("x0", nx)
    ref, theta = ca.MX.sym("ref", model.nr, n + 1), ca.MX.sym("theta", costs.n_theta)
    params = ca.MX.sym("p", len(ModelView(model).model_parameters))
    outs = assemble(w, x0, ref, params, *_value_oracle(costs, value, eliminate_x0, w, x0, ref, theta))
    names_out = ["h", "g", "a", "gap", "lbx", "ubx", "cost"]
    return ca.Function("sqp_qp_data", [w, x0, ref, theta, params], outs, ["w", "x0", "ref", "theta", "p"], names_out)


# ---- the step's functions ------------------------------------------------------------------------------------------


def build_step_function(model: PredictionModel, settings: MpcSettings, value_spec: ValueSpec | None) -> ca.Function:
    """The fused SQP iteration of ``settings.mode``.

    ``Function([w, x0, ref, theta, p], [w_next, cost, violation, x_tail, lam_a, lam_x, action, finite])``: ``w`` is
    the interleaved primal ``[x0 u0 ... xN]``, ``ref`` the references ``(nr, N+1)``. The QP is that of
    :func:`build_qp_data_function` with ``eliminate_x0``. ``w_next = [x0; w[nx:] + dw]``, ``cost`` is the objective
    at the linearisation point, ``violation`` the QP step's largest constraint violation (for the caller to check,
    since a plugin may report success while failing), ``x_tail = F(x_N, u_{N-1})`` at ``w_next`` (the next warm
    start's appended stage), ``action`` the env action of ``w_next``, and ``finite`` one
    number that is finite iff all of them are. The multipliers are outputs because CasADi's HPIPM interface writes
    them unconditionally.
    """
    nx, nu = model.nx, model.nu
    data = build_qp_data_function(model, settings, value_spec, eliminate_x0=True)
    w, x0, ref, theta, params = (ca.MX.sym(data.name_in(i), data.sparsity_in(i)) for i in range(5))
    hess, grad, a_qp, gaps, lbx, ubx, cost = data(w, x0, ref, theta, params)
    # qpOASES prints its licence banner through CasADi's stream (Python's stdout) here, and again when the first
    # call creates its solver (StepFunction.iterate), whatever its printLevel.
    with contextlib.redirect_stdout(io.StringIO()):
        qp = ca.conic("qp", settings.qp_solver, {"h": hess.sparsity(), "a": a_qp.sparsity()}, qp_options(model, settings))
    sol = qp(h=hess, g=grad, a=a_qp, lba=-gaps, uba=-gaps, lbx=lbx, ubx=ubx)
    dw = sol["x"]
    violation = ca.mmax(
        ca.vertcat(ca.fabs(ca.mtimes(a_qp, dw) + gaps) / (1 + ca.mmax(ca.fabs(gaps))), lbx - dw, dw - ubx, 0)
    )
    w_next = ca.vertcat(x0, w[nx:] + dw)
    nw = w.shape[0]
    x_tail = ModelView(model).parametric_dynamics()(w_next[nw - nx :], w_next[nw - nx - nu : nw - nx], params)
    outs = {"w_next": w_next, "cost": cost, "violation": violation, "x_tail": x_tail}
    outs["lam_a"], outs["lam_x"] = sol["lam_a"], sol["lam_x"]
    outs["action"] = model.action_function()(x0, w_next[nx : nx + nu])
    # NaN and inf propagate through the sums.
    outs["finite"] = cost + sum(ca.sumsqr(outs[k]) for k in ("w_next", "x_tail", "action") if k in outs)
    names_in = ["w", "x0", "ref", "theta", "p"]
    return ca.Function(f"sqp_step_{settings.mode}", [w, x0, ref, theta, params], list(outs.values()), names_in, list(outs))


def build_prepare_function(model: PredictionModel, settings: MpcSettings) -> ca.Function:
    """The start of a control step as one CasADi function, from the model's ``observation_function`` and
    ``shift_function`` (``model`` is a :class:`~sb3_dvmpc.mpc.interface.ModelView`, whose shift defaults to none).

    ``Function([obs, obs_prev, z_prev, x_tail, has_warm, p], [z, x0, ref, warm])``: ``z`` is the initial guess in the
    padded plan layout ``(N+1, nx+nu)`` row-major (row N's input part zero): the previous plan ``z_prev`` (planned
    for ``obs_prev``, with its appended state ``x_tail``) shifted by one stage into ``obs``'s frame, if
    ``has_warm`` is 1 and its state 1 lies within ``warm_start_tolerance`` of ``x0`` (then ``warm`` is 1), else
    the cold guess (``x0`` rolled out with zero input under the parameters ``p``). ``z``'s first state is ``x0``.
    """
    n, nx, nu = settings.horizon, model.nx, model.nu
    f_d = ModelView(model).parametric_dynamics()
    params = ca.MX.sym("p", f_d.nnz_in(2))
    obs_fn = model.observation_function(n)
    n_obs = obs_fn.nnz_in(0)
    obs, obs_prev = ca.MX.sym("obs", n_obs), ca.MX.sym("obs_prev", n_obs)
    z_flat, x_tail, has_warm = ca.MX.sym("z_prev", (nx + nu) * (n + 1)), ca.MX.sym("x_tail", nx), ca.MX.sym("has_warm")
    z_prev = ca.reshape(z_flat, nx + nu, n + 1)  # column k = row k of the padded plan
    x0, ref = obs_fn(obs)
    xs_warm = model.shift_function(n + 1)(ca.horzcat(z_prev[:nx, 1:], x_tail), obs_prev, obs)
    us_warm = ca.horzcat(z_prev[nx:, 1:n], z_prev[nx:, n - 1])  # the last input repeated
    warm = ca.logic_and(has_warm > 0.5, ca.mmax(ca.fabs(xs_warm[:, 0] - x0)) <= settings.warm_start_tolerance)
    xs_cold = f_d.mapaccum(n)(x0, ca.MX.zeros(nu, n), ca.repmat(params, 1, n))
    xs = ca.horzcat(x0, ca.if_else(warm, xs_warm[:, 1:], xs_cold))
    us = ca.horzcat(ca.if_else(warm, us_warm, ca.MX.zeros(nu, n)), ca.MX.zeros(nu, 1))
    fn = ca.Function(
        "sqp_prepare",
        [obs, obs_prev, z_flat, x_tail, has_warm, params],
        [ca.vec(ca.vertcat(xs, us)), x0, ca.vec(ref), warm],
        ["obs", "obs_prev", "z_prev", "x_tail", "has_warm", "p"],
        ["z", "x0", "ref", "warm"],
    )
    return fn.expand()  # scalar code: a few hundred operations, cheaper without MX's per-node overhead


def build_rollout_function(model: PredictionModel, horizon: int) -> ca.Function:
    """``Function([x0 (nx,), u (nu, N), p (n_p,)], [x (nx, N+1)])``: the states of ``x0`` under the inputs ``u``
    through ``F`` with the parameters ``p``."""
    f_d = ModelView(model).parametric_dynamics()
    x0, us, params = ca.MX.sym("x0", model.nx), ca.MX.sym("u", model.nu, horizon), ca.MX.sym("p", f_d.nnz_in(2))
    xs = f_d.mapaccum(horizon)(x0, us, ca.repmat(params, 1, horizon))
    return ca.Function("rollout", [x0, us, params], [ca.horzcat(x0, xs)])
