"""A real-time-iteration SQP for any :class:`~sb3_dvmpc.mpc.interface.PredictionModel`.

One control step:

1. split the observation into the initial state ``x0`` and the stage references;
2. take the initial guess: the previous plan of this ``env_index`` shifted by one stage into the new frame
   (``model.shift_state``), if its state 1 lies within ``warm_start_tolerance`` of ``x0``; otherwise a cold guess
   (``x0`` rolled out with zero input) and ``cold_start_iterations`` instead of ``sqp_iterations``;
3. per SQP iteration, one call of a single fused CasADi function through its buffer API (Python adds about a
   microsecond): it evaluates the value network once for every stage that needs it (a batched matrix "oracle":
   value, gradient and, for dmpc, Hessian-vector products), linearises the multiple-shooting RK4 dynamics and the
   costs into the Gauss-Newton QP (:mod:`sb3_dvmpc.mpc.costs` plus the damping ``mu * I``, and ``input_damping``
   on the inputs) in the interleaved variables ``[u0 x1 u1 ... xN]`` that HPIPM needs (``dx0 = 0`` eliminated),
   solves it with the chosen ``conic`` plugin and returns ``w + dw`` and the state appended to the next warm start;
4. check the return code, the finiteness (one summed number) and the constraint violation of the step (several
   plugins report success while failing), and fall back to a safe action on any failure: the shifted previous plan's
   input if there was a consistent one, else ``model.safe_action`` (braking). Failures are counted in ``n_failures``
   and drop the warm start.

Steps 1-2, and the map from the plan to the action, are fused into CasADi calls too when the model offers its
optional fast path (``observation_function``, ``shift_function``, ``action_function``; see
:mod:`sb3_dvmpc.mpc.interface`): one "prepare" call writes the guess, ``x0`` and ``ref`` into the step function's
buffers, and the step function returns the action. That cut the Python part of a step from about 0.13 ms to about
0.03 ms on the UGV; without the fast path the numpy members are used, with the same results.

The value weights enter every function as one parameter vector, held in a numpy array that the buffers point at:
:meth:`MpcSolver.set_value_parameters` only copies new numbers into it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from .costs import CostBuilder, check_mode
from .interface import PredictionModel, check_prediction_model, has_fast_path
from .settings import MODES, MpcSettings
from .value import ValueSpec


@dataclass(frozen=True)
class MpcResult:
    """What one control step returns (enough to apply, log and plot it)."""

    action: np.ndarray
    """Env action ``(n_act,)``; finite even when the solve failed."""
    status: str
    """``"solved"``, or the failure: ``"qp_inaccurate"`` (the QP step violates the linearised constraints, as any
    answer to an infeasible QP does), ``"non_finite"`` (NaN/inf in the step, the cost or the action) or
    ``"qp_failed"`` (the CasADi call itself returned an error)."""
    success: bool
    """True if every SQP iteration succeeded."""
    solve_time: float
    """Wall time of the whole step in seconds, Python included."""
    iterations: int
    """SQP iterations (QPs) run, the failed one included."""
    x_plan: np.ndarray
    """Planned states ``(N+1, nx)`` (on failure: the fallback plan)."""
    u_plan: np.ndarray
    """Planned inputs ``(N, nu)`` (on failure: the fallback plan)."""
    cost: float = math.nan
    """The cost (of the mode's objective) at the last linearisation point; NaN on failure."""
    warm_started: bool = False
    """True if the step started from the shifted previous plan."""


_QP_DEFAULTS: dict[str, dict[str, Any]] = {
    # Finite "infinity": HPIPM misbehaves with CasADi's 1e8 default (max-iteration failures).
    # "speed_abs" (no residuals computed, stops on the duality measure) with that measure at 1e-12 and a small
    # initial barrier mu0 = 1e-3: on closed-loop RTI QPs of the UGV (random 2x64 value, N = 20) it took 5-6
    # interior-point iterations of about 45 us where "speed" (relative residuals 1e-8, HPIPM's mu0) took 8-9 of
    # about 65 us, and it was closer to a 1e-10 "robust" solve (1e-5 vs 1e-4 on the tail inputs, 1e-7 on the applied
    # one). "speed_abs" at its default 1e-8 measure differed by 3e-2 on the ill-conditioned tail inputs. Our own
    # violation check still rejects an inaccurate step.
    "hpipm": {"inf": 1e4, "hpipm": {"mode": "speed_abs", "mu0": 1e-3, "res_m_max": 1e-12, "iter_max": 100}},
    # Without enableEqualities qpOASES is 7-10x slower on the gap equalities.
    "qpoases": {"enableEqualities": True, "printLevel": "none", "sparse": True, "schur": False},
    "osqp": {"osqp": {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 10000, "polish": True}},
    "piqp": {"piqp": {"verbose": False}},
    "proxqp": {"proxqp": {"eps_abs": 1e-8, "max_iter": 10000}},
    "daqp": {},
}


def _all_finite(a: np.ndarray) -> bool:
    # A dot product is finite only if every entry is (NaN and inf propagate; overflow falls back to the exact test):
    # several times cheaper than np.isfinite(a).all() on these small arrays, and it runs every step.
    return math.isfinite(a.dot(a)) or bool(np.isfinite(a).all())


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


class _Buffered:
    """A CasADi function with numpy arrays bound to its buffer: ``arrays[i]`` in, ``outs[j]`` out."""

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self.buffer, self._eval = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.outs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self.args):
            self.buffer.set_arg(i, memoryview(a))
        for j, r in enumerate(self.outs):
            self.buffer.set_res(j, memoryview(r))

    def __call__(self) -> int:
        self._eval()
        return self.buffer.ret()


class _StepFunction:
    """The fused SQP iteration of one mode, with numpy arrays bound to its buffer.

    The plan lives in a padded ``(N+1, nx+nu)`` array ``z`` (row k is ``[x_k u_k]``, row N's input part unused): its
    first ``nw`` entries are the contiguous ``w`` the function reads, and ``xs``/``us`` are views of its states and
    inputs, so the warm start is shifted and the result read without reshuffling.

    With a ``prepare`` function (the model's fast path, see :meth:`MpcSolver.build_prepare_function`) its results are
    bound to this object's ``z``, ``x0`` and ``ref``: one call splits the observation, shifts the warm start, checks
    it and writes the initial guess in place.
    """

    _FEAS_TOL: float = 1e-5

    def __init__(self, fn: ca.Function, n: int, nx: int, nu: int, prepare: ca.Function | None = None) -> None:
        self.fn = fn
        self._buf, self._eval = fn.buffer()
        self.z = np.zeros((n + 1, nx + nu))
        self.w = self.z.reshape(-1)[: n * (nx + nu) + nx]  # a view: z is C-contiguous
        self.xs = self.z[:, :nx]  # (N+1, nx) view
        self.us = self.z[:n, nx:]  # (N, nu) view
        self.x0, self.ref, self.theta = (np.zeros(fn.nnz_in(i)) for i in range(1, 4))
        for i, a in enumerate((self.w, self.x0, self.ref, self.theta)):
            self._buf.set_arg(i, memoryview(a))
        self.outs = {name: np.zeros(fn.nnz_out(name)) for name in fn.name_out()}
        for i, name in enumerate(fn.name_out()):
            self._buf.set_res(i, memoryview(self.outs[name]))
        self.w_next, self.cost, self.violation = self.outs["w_next"], self.outs["cost"], self.outs["violation"]
        self.x_tail, self.finite = self.outs["x_tail"], self.outs["finite"]
        self.action: np.ndarray | None = self.outs.get("action")
        self.prepare_fn = prepare
        if prepare is not None:
            self._pbuf, self._peval = prepare.buffer()
            # Inputs: the observation, then the warm start (previous observation, plan, appended state, a 0/1 flag).
            self.p_obs, self.p_obs_prev, self.p_z, self.p_tail, self.p_has = (np.zeros(prepare.nnz_in(i)) for i in range(5))
            for i, a in enumerate((self.p_obs, self.p_obs_prev, self.p_z, self.p_tail, self.p_has)):
                self._pbuf.set_arg(i, memoryview(a))
            self.p_warm = np.zeros(1)
            for i, r in enumerate((self.z.reshape(-1), self.x0, self.ref, self.p_warm)):
                self._pbuf.set_res(i, memoryview(r))

    def prepare(self, obs: np.ndarray, warm: _WarmStart | None) -> bool:
        """Write the initial guess for ``obs`` (the shifted warm start if consistent, else the cold guess), ``x0``
        and ``ref`` in one CasADi call; returns True if the warm start was used."""
        np.copyto(self.p_obs, obs)
        if warm is None:
            self.p_has[0] = 0.0
        else:
            np.copyto(self.p_obs_prev, warm.obs)
            np.copyto(self.p_z, warm.z.reshape(-1))
            np.copyto(self.p_tail, warm.x_tail)
            self.p_has[0] = 1.0
        self._peval()
        return self.p_warm[0] > 0.5

    def iterate(self) -> str:
        """One SQP iteration in place (``w <- w + dw``); returns ``"solved"`` or the failure."""
        try:
            self._eval()
        except RuntimeError:
            return "qp_failed"  # error_on_fail: the plugin reported a failure (e.g. infeasible)
        if self._buf.ret() != 0:
            return "qp_failed"
        # "finite" sums the cost and the squares of the outputs: finite iff all of them are (up to an overflow).
        if not math.isfinite(self.finite[0]) and not self._exactly_finite():
            return "non_finite"
        # Several plugins report success while failing: check the step's feasibility ourselves.
        if self.violation[0] > self._FEAS_TOL:
            return "qp_inaccurate"
        self.w[:] = self.w_next
        return "solved"

    def _exactly_finite(self) -> bool:
        arrays = (self.cost, self.w_next, self.x_tail) + (() if self.action is None else (self.action,))
        return all(bool(np.isfinite(a).all()) for a in arrays)


@dataclass
class _WarmStart:
    z: np.ndarray  # (N+1, nx+nu) the plan in _StepFunction.z's layout
    x_tail: np.ndarray  # (nx,) F(x_N, u_{N-1}): the shifted plan's appended state
    obs: np.ndarray  # the observation the plan was made for


class MpcSolver:
    """RTI-SQP MPC over a prediction model, in the mode that ``settings.mode`` names.

    :param model: the robot's prediction model (see :class:`~sb3_dvmpc.mpc.interface.PredictionModel`)
    :param settings: the options (see :class:`~sb3_dvmpc.mpc.settings.MpcSettings`)
    :param value_spec: the value architecture; required in the modes ``tdmpc`` and ``dmpc``. Until
        :meth:`set_value_parameters` is called the weights are zero (a constant value).

    The CasADi functions are built lazily, once per mode, and never pickled: pickling keeps ``(model, settings,
    value_spec, value_parameters)`` and the unpickled solver rebuilds what it needs (warm starts are not kept).
    """

    def __init__(
        self, model: PredictionModel, settings: MpcSettings | None = None, value_spec: ValueSpec | None = None
    ) -> None:
        settings = settings if settings is not None else MpcSettings()
        check_prediction_model(model)
        if not isinstance(settings, MpcSettings):
            raise TypeError(f"settings must be an MpcSettings, got {type(settings).__name__}.")
        if settings.horizon > model.max_horizon:
            raise ValueError(
                f"MpcSettings.horizon={settings.horizon} is outside the allowed range 1..{model.max_horizon} "
                "(the model's max_horizon, e.g. the env's preview length)."
            )
        check_mode(model, settings, value_spec)
        self._model = model
        self._settings = settings
        self._value_spec = value_spec
        self._theta = np.zeros(value_spec.n_params if value_spec is not None else 0)
        self.n_failures = 0
        """Total failed control steps (each one gave a safe action)."""
        self._init_runtime()

    def _init_runtime(self) -> None:
        self._steps: dict[str, _StepFunction] = {}
        self._warm: dict[int, _WarmStart] = {}
        self._aux: dict[str, _Buffered] = {}

    # ---- pickling: keep what rebuilds the solver, never CasADi objects -----------------------------------------

    def __getstate__(self) -> dict[str, Any]:
        return {
            "model": self._model,
            "settings": self._settings,
            "value_spec": self._value_spec,
            "theta": self._theta.copy(),
            "n_failures": self.n_failures,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._model = state["model"]
        self._settings = state["settings"]
        self._value_spec = state["value_spec"]
        self._theta = np.asarray(state["theta"], dtype=float).copy()
        self.n_failures = state["n_failures"]
        self._init_runtime()

    # ---- properties ------------------------------------------------------------------------------------------------

    @property
    def model(self) -> PredictionModel:
        """The prediction model."""
        return self._model

    @property
    def settings(self) -> MpcSettings:
        """The settings (the current mode included)."""
        return self._settings

    @property
    def value_spec(self) -> ValueSpec | None:
        """The value architecture, or None."""
        return self._value_spec

    @property
    def horizon(self) -> int:
        """The horizon N."""
        return self._settings.horizon

    @property
    def mode(self) -> str:
        """The objective; assigning another mode validates it (its functions are built on first use, then cached)."""
        return self._settings.mode

    @mode.setter
    def mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"mode={mode!r} is not allowed; allowed: {MODES}.")
        settings = replace(self._settings, mode=mode)
        check_mode(self._model, settings, self._value_spec)
        self._settings = settings
        # A plan of another objective is a poor warm start; start each env fresh.
        self._warm.clear()

    @property
    def value_parameters(self) -> np.ndarray:
        """The current flat value weights (a copy)."""
        return self._theta.copy()

    def set_value_parameters(self, theta: np.ndarray) -> None:
        """Load new value weights (float64 flat, the order of :func:`~sb3_dvmpc.mpc.value.flat_parameters`).

        Nothing is rebuilt: the numbers are copied into the array that every step function reads.
        """
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape != self._theta.shape:
            raise ValueError(f"theta has shape {theta.shape}; the value has {self._theta.shape[0]} parameters.")
        if not np.all(np.isfinite(theta)):
            raise ValueError("theta contains non-finite values; refusing to load them into the MPC.")
        np.copyto(self._theta, theta)
        for fn in self._steps.values():
            np.copyto(fn.theta, theta)

    def reset(self, env_index: int | None = None) -> None:
        """Drop the warm start of one env (or of all envs if ``env_index`` is None)."""
        if env_index is None:
            self._warm.clear()
        else:
            self._warm.pop(env_index, None)

    # ---- building -------------------------------------------------------------------------------------------------

    def _discrete_dynamics(self) -> ca.Function:
        m, s = self._model, self._settings
        f = m.dynamics()
        x = ca.SX.sym("x", m.nx)
        u = ca.SX.sym("u", m.nu)
        h = m.dt / s.rk4_substeps
        xn = x
        for _ in range(s.rk4_substeps):
            k1 = f(xn, u)
            k2 = f(xn + h / 2 * k1, u)
            k3 = f(xn + h / 2 * k2, u)
            k4 = f(xn + h * k3, u)
            xn = xn + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function("F", [x, u], [xn], ["x", "u"], ["x_next"])

    def _variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        x_lb, x_ub, u_lb, u_ub = (np.asarray(b, dtype=float) for b in self._model.bounds())
        n = self.horizon
        lb = np.concatenate([np.tile(np.concatenate([x_lb, u_lb]), n), x_lb])
        ub = np.concatenate([np.tile(np.concatenate([x_ub, u_ub]), n), x_ub])
        if not (np.all(np.isfinite(lb)) and np.all(np.isfinite(ub))):
            raise ValueError("model.bounds() must be finite (QP solvers misbehave with infinite bounds; use e.g. 1e4).")
        return lb, ub

    def _qp_options(self) -> dict[str, Any]:
        s = self._settings
        opts = _merge(_QP_DEFAULTS[s.qp_solver], dict(s.qp_options))
        # A plugin error inside the fused function makes CasADi print the whole QP (hundreds of lines) to stdout, and
        # its status is not visible through the fused call anyway: the step is judged by our own checks instead
        # (finite, and within tolerance of every constraint; an infeasible QP's answer cannot pass the latter).
        opts.update({"error_on_fail": False, "print_time": False})
        if s.qp_solver == "hpipm":
            m, n = self._model, self.horizon
            # Stage 0 has no state variables: the step function eliminates dx0 = 0.
            opts.update({"N": n, "nx": [0] + [m.nx] * n, "nu": [m.nu] * n + [0], "ng": [0] * (n + 1)})
        return opts

    def build_qp_data_function(self, mode: str | None = None) -> ca.Function:
        """The Gauss-Newton QP of ``mode`` (default: the current one) at a linearisation point.

        ``Function([w, x0, ref, theta], [h, g, a, gap, lbx, ubx, cost])``: the QP in the step ``dw`` is
        ``min 1/2 dw' h dw + g' dw`` s.t. ``a dw = -gap`` and ``lbx <= dw <= ubx``; ``cost`` is the objective at ``w``.
        """
        return self._qp_data(mode, eliminate_x0=False)

    def _qp_data(self, mode: str | None, eliminate_x0: bool) -> ca.Function:
        """The QP data function; with ``eliminate_x0`` the linearisation point's first state is the input ``x0``
        and the QP is in ``dw[nx:]`` only (the step function's form, see :meth:`build_step_function`)."""
        m = self._model
        settings = self._settings if mode is None else replace(self._settings, mode=mode)
        n, nx, nu, nr, nv = settings.horizon, m.nx, m.nu, m.nr, m.n_value
        nz = nx + nu
        nw = n * nz + nx
        costs = CostBuilder(m, settings, self._value_spec)
        gamma = settings.gamma
        dmpc = settings.mode == "dmpc"
        lie = dmpc and not costs.difference_stages  # the Lie stage terms need Hessian-vector products
        omega = costs.node_value_weights(n)  # the value's weight on every node (see CostBuilder.node_value_weights)
        n_cols = (n + 1 if dmpc else 1) if costs.uses_value else 0
        exact = costs.uses_value and costs.curvature == "hessian"  # the value's input Hessians are inputs
        first = nx if eliminate_x0 else 0  # the first QP variable

        # Scalar (SX) code: the linearisation of everything but the value network, and the QP's assembly.
        w_s = ca.SX.sym("w", nw)
        x0_s = ca.SX.sym("x0", nx)
        ref_s = ca.SX.sym("ref", nr, n + 1)
        v_s, g_s, hq_s = ca.SX.sym("V", 1, n_cols), ca.SX.sym("G", nv, n_cols), ca.SX.sym("HQ", nv, n_cols)
        # The value's input Hessian at the last node, used at every node that has a value term ("hessian" curvature).
        hs_s = ca.SX.sym("HS", nv, nv if exact else 0)
        node_hessian = hs_s if exact else ca.SX(nv, nv)

        w_lin = ca.vertcat(x0_s, w_s[nx:]) if eliminate_x0 else w_s  # the linearisation point
        xs = [w_lin[k * nz : k * nz + nx] for k in range(n)] + [w_lin[n * nz :]]
        us = [w_lin[k * nz + nx : (k + 1) * nz] for k in range(n)]
        refs = [ref_s[:, k] for k in range(n + 1)]

        f_d = self._discrete_dynamics()
        stage, term = costs.stage_function(), costs.terminal_function()
        if costs.uses_value:
            value_node = costs.value_terminal_function()
            value_stage = costs.value_stage_function() if lie else None
        cost = 0
        h_blocks, g_blocks, gap_rows, gaps = [], [], [], []
        for k in range(n + 1):
            rdisc = gamma ** (k - 1) if k > 0 else 0.0  # the reward of step k-1 sits on x_k
            if k < n:
                c, g, h = stage(xs[k], us[k], refs[k], refs[k + 1], rdisc)
                if lie:
                    cv, gv, hv = value_stage(
                        xs[k], us[k], refs[k], refs[k + 1], gamma**k, g_s[:, k], hq_s[:, k]
                    )
                    c, g, h = c + cv, g + gv, h + hv
                elif dmpc:
                    cv, gv, hv = value_node(xs[k], refs[k], omega[k], v_s[:, k], g_s[:, k], node_hessian)
                    # Node 0's term +V(x_0) is concave but x_0 is fixed: its curvature is left out.
                    hv = hv if k > 0 else ca.SX(nx, nx)
                    c, g, h = c + cv, g + ca.vertcat(gv, ca.SX(nu, 1)), h + ca.diagcat(hv, ca.SX(nu, nu))
                x_next = f_d(xs[k], us[k])
                jac = ca.densify(ca.jacobian(x_next, ca.vertcat(xs[k], us[k])))
                gap_rows.append(jac)
                gaps.append(x_next - xs[k + 1])
            else:
                c, g, h = term(xs[n], refs[n], refs[n - 1], rdisc)
                if costs.uses_value:
                    cv, gv, hv = value_node(xs[n], refs[n], omega[n], v_s[:, -1], g_s[:, -1], node_hessian)
                    c, g, h = c + cv, g + gv, h + hv
            if k == 0 and eliminate_x0:
                # x0 is fixed: only the input block of stage 0 is a QP variable.
                g, h = g[nx:], h[nx:, nx:]
            cost += c
            g_blocks.append(g)
            h_blocks.append(h)
        damp = np.full(nw, settings.mu)
        for k in range(n):
            damp[k * nz + nx : (k + 1) * nz] += settings.input_damping
        hess = ca.diagcat(*h_blocks) + ca.diag(ca.DM(damp[first:]))
        grad = ca.vertcat(*g_blocks)
        # Gap rows A_k dx_k + B_k du_k - dx_{k+1} = -(F(x_k, u_k) - x_{k+1}), in HPIPM's block layout.
        rows = []
        for k in range(n):
            blocks = [ca.SX(nx, nz - first)] + [ca.SX(nx, nz) for _ in range(n - 1)] + [ca.SX(nx, nx)]
            blocks[k] = gap_rows[k][:, first:] if k == 0 else gap_rows[k]  # dx0 = 0 if eliminated
            blocks[k + 1] = ca.horzcat(-ca.SX.eye(nx), ca.SX(nx, nu)) if k + 1 < n else -ca.SX.eye(nx)
            rows.append(ca.horzcat(*blocks))
        a_qp = ca.vertcat(*rows)
        gap = ca.vertcat(*gaps)
        lb, ub = self._variable_bounds()
        if eliminate_x0:
            lbx, ubx = ca.DM(lb[nx:]) - w_s[nx:], ca.DM(ub[nx:]) - w_s[nx:]
        else:
            lbx = ca.vertcat(x0_s - w_s[:nx], ca.DM(lb[nx:]) - w_s[nx:])
            ubx = ca.vertcat(x0_s - w_s[:nx], ca.DM(ub[nx:]) - w_s[nx:])
        post = ca.Function("sqp_qp_data", [w_s, x0_s, ref_s, v_s, g_s, hq_s, hs_s], [hess, grad, a_qp, gap, lbx, ubx, cost])

        # Matrix (MX) code: the value network over all its query points at once, then the QP solver.
        w = ca.MX.sym("w", nw)
        x0 = ca.MX.sym("x0", nx)
        ref = ca.MX.sym("ref", nr, n + 1)
        theta = ca.MX.sym("theta", costs.n_theta)
        v_m, g_m, hq_m, hs_m = ca.MX(1, 0), ca.MX(nv, 0), ca.MX(nv, 0), ca.MX(nv, 0)
        if costs.uses_value:
            points = costs.value_points_function()
            if dmpc:
                cols = [points(xs[k], us[k], refs[k], refs[k + 1]) for k in range(n)]
                s_cols = ca.horzcat(*[c[0] for c in cols], m.value_input(xs[n], refs[n]))
                q_cols = ca.horzcat(*[c[1] for c in cols], ca.SX.zeros(nv, 1))
            else:
                s_cols, q_cols = m.value_input(xs[n], refs[n]), ca.SX.zeros(nv, 0)
            pre = ca.Function("value_points", [w_s, x0_s, ref_s], [s_cols, q_cols])
            s_m, q_m = pre(w, x0, ref)
            if exact and n_cols == 1:
                v_m, g_m, hs_m = costs.value_hessian_oracle(s_m, theta)
            else:
                # The Lie stage terms need Hessian-vector products along the value input's rate.
                v_m, g_m, hq_m = costs.value_oracle(s_m, theta, q_m if lie else None)
                if exact:
                    _, _, hs_m = costs.value_hessian_oracle(s_m[:, -1], theta)  # the last node's only
            if hq_m is None:
                hq_m = ca.MX.zeros(nv, n_cols)
        outs = post(w, x0, ref, v_m, g_m, hq_m, hs_m)
        return ca.Function(
            "sqp_qp_data", [w, x0, ref, theta], outs, ["w", "x0", "ref", "theta"], ["h", "g", "a", "gap", "lbx", "ubx", "cost"]
        )

    def build_step_function(self, mode: str | None = None) -> ca.Function:
        """The fused SQP iteration of ``mode`` (default: the current one).

        ``Function([w, x0, ref, theta], [w_next, cost, violation, x_tail, lam_a, lam_x])``: ``w`` is the interleaved
        primal ``[x0 u0 ... xN]``, ``ref`` the references ``(nr, N+1)``. The QP is the Gauss-Newton QP of
        :meth:`build_qp_data_function` linearised at ``w`` with its first state replaced by ``x0``, with ``dx0 = 0``
        eliminated: HPIPM then has no zero-width bounds on stage 0, which took it about one interior-point iteration
        more. ``w_next = [x0; w[nx:] + dw]``, ``cost`` is the objective at the linearisation point, ``violation`` the
        QP step's largest constraint violation (checked by the caller, since several plugins report success while
        failing), ``x_tail = F(x_N, u_{N-1})`` at ``w_next`` (the next warm start's appended stage). The multipliers
        are outputs because CasADi's HPIPM interface writes them unconditionally (an unused output crashed it).
        """
        settings = self._settings if mode is None else replace(self._settings, mode=mode)
        m = self._model
        nx, nu = m.nx, m.nu
        data = self._qp_data(settings.mode, eliminate_x0=True)
        w, x0, ref, theta = (ca.MX.sym(data.name_in(i), data.sparsity_in(i)) for i in range(4))
        hess, grad, a_qp, gaps, lbx, ubx, cost = data(w, x0, ref, theta)
        qp = ca.conic("qp", settings.qp_solver, {"h": hess.sparsity(), "a": a_qp.sparsity()}, self._qp_options())
        sol = qp(h=hess, g=grad, a=a_qp, lba=-gaps, uba=-gaps, lbx=lbx, ubx=ubx)
        dw = sol["x"]
        violation = ca.mmax(
            ca.vertcat(ca.fabs(ca.mtimes(a_qp, dw) + gaps) / (1 + ca.mmax(ca.fabs(gaps))), lbx - dw, dw - ubx, 0)
        )
        w_next = ca.vertcat(x0, w[nx:] + dw)
        nw = w.shape[0]
        x_tail = self._discrete_dynamics()(w_next[nw - nx :], w_next[nw - nx - nu : nw - nx])
        outs = {"w_next": w_next, "cost": cost, "violation": violation, "x_tail": x_tail}
        outs["lam_a"], outs["lam_x"] = sol["lam_a"], sol["lam_x"]
        if has_fast_path(m):
            outs["action"] = m.action_function()(x0, w_next[nx : nx + nu])
        # One number that is finite iff every output the caller reads is (NaN and inf propagate through the sums).
        outs["finite"] = cost + sum(ca.sumsqr(outs[k]) for k in ("w_next", "x_tail", "action") if k in outs)
        names_in = ["w", "x0", "ref", "theta"]
        return ca.Function(f"sqp_step_{settings.mode}", [w, x0, ref, theta], list(outs.values()), names_in, list(outs))

    def build_prepare_function(self) -> ca.Function:
        """The start of a control step as one CasADi function (needs the model's fast path, see
        :func:`~sb3_dvmpc.mpc.interface.has_fast_path`).

        ``Function([obs, obs_prev, z_prev, x_tail, has_warm], [z, x0, ref, warm])``: ``z`` is the initial guess in the
        padded plan layout ``(N+1, nx+nu)`` row-major (row N's input part zero): the previous plan ``z_prev`` (planned
        for ``obs_prev``, with its appended state ``x_tail``) shifted by one stage into ``obs``'s frame, if
        ``has_warm`` is 1 and its state 1 lies within ``warm_start_tolerance`` of ``x0`` (then ``warm`` is 1), else
        the cold guess (``x0`` rolled out with zero input). ``z``'s first state is ``x0``.
        """
        m, n, s = self._model, self.horizon, self._settings
        nx, nu = m.nx, m.nu
        obs_fn = m.observation_function(n)
        n_obs = obs_fn.nnz_in(0)
        obs, obs_prev = ca.MX.sym("obs", n_obs), ca.MX.sym("obs_prev", n_obs)
        z_flat, x_tail, has_warm = ca.MX.sym("z_prev", (nx + nu) * (n + 1)), ca.MX.sym("x_tail", nx), ca.MX.sym("has_warm")
        z_prev = ca.reshape(z_flat, nx + nu, n + 1)  # column k = row k of the padded plan
        x0, ref = obs_fn(obs)
        xs_warm = m.shift_function(n + 1)(ca.horzcat(z_prev[:nx, 1:], x_tail), obs_prev, obs)
        us_warm = ca.horzcat(z_prev[nx:, 1:n], z_prev[nx:, n - 1])  # the last input repeated
        warm = ca.logic_and(has_warm > 0.5, ca.mmax(ca.fabs(xs_warm[:, 0] - x0)) <= s.warm_start_tolerance)
        xs_cold = self._discrete_dynamics().mapaccum(n)(x0, ca.MX.zeros(nu, n))
        xs = ca.horzcat(x0, ca.if_else(warm, xs_warm[:, 1:], xs_cold))
        us = ca.horzcat(ca.if_else(warm, us_warm, ca.MX.zeros(nu, n)), ca.MX.zeros(nu, 1))
        fn = ca.Function(
            "sqp_prepare",
            [obs, obs_prev, z_flat, x_tail, has_warm],
            [ca.vec(ca.vertcat(xs, us)), x0, ca.vec(ref), warm],
            ["obs", "obs_prev", "z_prev", "x_tail", "has_warm"],
            ["z", "x0", "ref", "warm"],
        )
        return fn.expand()  # scalar code: a few hundred operations, cheaper without MX's per-node overhead

    def _step_function(self) -> _StepFunction:
        mode = self._settings.mode
        fn = self._steps.get(mode)
        if fn is None:
            prepare = self.build_prepare_function() if has_fast_path(self._model) else None
            fn = _StepFunction(self.build_step_function(mode), self.horizon, self._model.nx, self._model.nu, prepare)
            np.copyto(fn.theta, self._theta)
            self._steps[mode] = fn
        return fn

    def _aux_function(self, name: str) -> _Buffered:
        fn = self._aux.get(name)
        if fn is None:
            if name != "rollout":
                raise KeyError(name)
            m, n = self._model, self.horizon
            f_d = self._discrete_dynamics()
            x0 = ca.MX.sym("x0", m.nx)
            us = ca.MX.sym("u", m.nu, n)
            fn = _Buffered(ca.Function("rollout", [x0, us], [ca.horzcat(x0, f_d.mapaccum(n)(x0, us))]))
            self._aux[name] = fn
        return fn

    # ---- stepping -------------------------------------------------------------------------------------------------

    def _cold_plan(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, n = self._model, self.horizon
        roll = self._aux_function("rollout")
        roll.args[0][:] = x0
        roll.args[1][:] = 0.0
        roll()
        return roll.outs[0].reshape(n + 1, m.nx).copy(), np.zeros((n, m.nu))

    def _shift_into(self, fn: _StepFunction, warm: _WarmStart, obs: np.ndarray) -> None:
        """Write the previous plan, shifted by one stage into the new frame, into ``fn``'s plan."""
        n, nx = self.horizon, self._model.nx
        z, zp = fn.z, warm.z
        z[: n - 1] = zp[1:n]
        z[n - 1, :nx] = zp[n, :nx]
        z[n - 1, nx:] = zp[n - 1, nx:]  # the last input repeated
        z[n, :nx] = warm.x_tail
        fn.xs[:] = self._model.shift_state(fn.xs, warm.obs, obs)

    def _prepare(self, fn: _StepFunction, obs: np.ndarray, warm: _WarmStart | None) -> bool:
        """Write the initial guess, ``x0`` and ``ref`` into ``fn``; True if the warm start was used."""
        if fn.prepare_fn is not None:
            if obs.shape != fn.p_obs.shape:
                raise ValueError(f"observation has shape {obs.shape}; the model reads ({fn.p_obs.shape[0]},).")
            return fn.prepare(obs, warm)
        # The generic path: the model's numpy maps.
        m, s = self._model, self._settings
        x0, ref = m.split_observation(obs, self.horizon)
        x0 = np.asarray(x0, dtype=float)
        warm_started = False
        if warm is not None:
            self._shift_into(fn, warm, obs)
            # Python scalars: numpy's per-call overhead dominates on a few numbers.
            warm_started = max(map(abs, (fn.xs[0] - x0).tolist())) <= s.warm_start_tolerance
        if not warm_started:
            xs, us = self._cold_plan(x0)
            fn.xs[:] = xs
            fn.us[:] = us
        fn.xs[0] = x0
        fn.x0[:] = x0
        fn.ref[:] = np.asarray(ref, dtype=float).ravel()  # (N+1, nr) row-major = CasADi's (nr, N+1) column-major
        return warm_started

    def step(self, obs: np.ndarray, env_index: int = 0, episode_start: bool = False) -> MpcResult:
        """Plan from one observation ``(obs_dim,)`` and return the action and the plan.

        :param obs: the env observation
        :param env_index: which env's warm start to use and update (one per env of a VecEnv)
        :param episode_start: True on the first step of an episode (the warm start is dropped)
        :raises ValueError: if the observation is not finite (or not of the model's length)
        """
        t_start = time.perf_counter()
        obs = np.asarray(obs, dtype=float)
        if not _all_finite(obs):
            raise ValueError(f"observation contains non-finite values: {obs}")
        fn = self._step_function()
        if episode_start:
            self._warm.pop(env_index, None)
        warm = self._warm.get(env_index)
        warm_started = self._prepare(fn, obs, warm)

        status, iterations = "solved", 0
        for _ in range(self._settings.sqp_iterations if warm_started else self._settings.cold_start_iterations):
            iterations += 1
            status = fn.iterate()
            if status != "solved":
                break
        if status == "solved":
            if fn.action is not None:
                action = fn.action.copy()  # checked finite by iterate()
            else:
                action = np.asarray(self._model.action_from_plan(fn.x0.copy(), fn.us[0].copy()), dtype=float)
            if fn.action is not None or _all_finite(action):
                if warm is None:
                    self._warm[env_index] = _WarmStart(fn.z.copy(), fn.x_tail.copy(), obs.copy())
                else:  # reuse this env's arrays: the plan just consumed is not needed any more
                    np.copyto(warm.z, fn.z)
                    np.copyto(warm.x_tail, fn.x_tail)
                    np.copyto(warm.obs, obs)
                return MpcResult(
                    action,
                    status,
                    True,
                    time.perf_counter() - t_start,
                    iterations,
                    fn.xs.copy(),
                    fn.us.copy(),
                    float(fn.cost[0]),
                    warm_started,
                )
            status = "non_finite"
        return self._fail(fn, obs, env_index, warm, warm_started, status, iterations, t_start)

    def _fail(
        self,
        fn: _StepFunction,
        obs: np.ndarray,
        env_index: int,
        warm: _WarmStart | None,
        warm_started: bool,
        status: str,
        iterations: int,
        t_start: float,
    ) -> MpcResult:
        """Count the failure, forget the warm start, and act safely: the shifted previous plan if it was consistent,
        else the model's safe action."""
        m, n = self._model, self.horizon
        self.n_failures += 1
        action = None
        x0 = fn.x0.copy()
        if warm_started:
            self._prepare(fn, obs, warm)  # the shifted plan again (the iterations overwrote it)
            xs, us = fn.xs.copy(), fn.us.copy()
            action = np.asarray(m.action_from_plan(x0, us[0]), dtype=float)
        self._warm.pop(env_index, None)
        if action is None or not np.all(np.isfinite(action)):
            action = np.asarray(m.safe_action(x0), dtype=float)
            xs, us = self._cold_plan(x0)
            if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(us))):
                # Even the model's rollout is not finite: report a plan that holds the initial state.
                xs, us = np.tile(x0, (n + 1, 1)), np.zeros((n, m.nu))
        return MpcResult(action, status, False, time.perf_counter() - t_start, iterations, xs, us, math.nan, warm_started)
