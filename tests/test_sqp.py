"""The RTI-SQP solver: known optima, constraints, closed-loop tracking, failures, warm starts, modes and settings."""

from __future__ import annotations

import pickle
from dataclasses import replace
from typing import Any

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
import torch

from sb3_dvmpc.mpc import QP_SOLVERS, CostBuilder, MpcResult, MpcSettings, MpcSolver, ValueNet, ValueSpec, flat_parameters
from sb3_dvmpc.mpc.interface import ModelView
from ugv_envs.prediction import UGVPredictionModel

SPEC = ValueSpec(5, (64, 64), input_scale=UGVPredictionModel.value_input_scale, output_scale=2.0)
TOL = 1e-6
NO_PARAMS = np.zeros(0)  # the model parameters input of a model that declares none


def _theta(seed: int = 0) -> np.ndarray:
    torch.manual_seed(seed)
    return flat_parameters(ValueNet(SPEC).double())


def _env(path: str = "curves", tau: float = 0.0, **kwargs: Any) -> gym.Env:
    return gym.make("ugv_envs:UGV/PathTracking-v0", path=path, turn_time_constant=tau, **kwargs)


def _solver(mode: str = "tdmpc", **kwargs: Any) -> MpcSolver:
    solver = MpcSolver(UGVPredictionModel(), MpcSettings(mode=mode, **kwargs), SPEC)
    solver.set_value_parameters(_theta())
    return solver


def _drive(solver: MpcSolver, steps: int, path: str = "curves") -> tuple[np.ndarray, MpcResult]:
    """Run ``solver`` in closed loop from a fixed start; the observation after ``steps`` steps and the last result."""
    env = _env(path=path)
    obs, _ = env.reset(seed=0)
    for k in range(steps):
        result = solver.step(obs, episode_start=k == 0)
        obs, *_ = env.step(result.action)
    return obs, result


def _check_plan(model: UGVPredictionModel, x_plan: np.ndarray, u_plan: np.ndarray, n: int) -> None:
    x_lb, x_ub, u_lb, u_ub = model.bounds()
    assert x_plan.shape == (n + 1, 5) and u_plan.shape == (n, 2)
    assert np.all(np.isfinite(x_plan)) and np.all(np.isfinite(u_plan))
    assert np.all(u_plan >= u_lb - TOL) and np.all(u_plan <= u_ub + TOL)
    assert np.all(x_plan[1:] >= x_lb - TOL) and np.all(x_plan[1:] <= x_ub + TOL)


# ---- a linear-quadratic problem with a known optimum -------------------------------------------------------------


class DoubleIntegrator:
    """A 1-d double integrator as a PredictionModel; the expert cost is a plain LQR cost on the state."""

    nx, nu, nr, n_value = 2, 1, 1, 2
    dt = 0.1
    max_horizon = 30
    reward_is_differentiable = True
    q, r, qn = np.array([1.0, 0.1]), np.array([0.01]), np.array([10.0, 1.0])

    def dynamics(self) -> ca.Function:
        x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
        return ca.Function("f", [x, u], [ca.vertcat(x[1], u[0])])

    def discrete_dynamics(self) -> ca.Function:
        # Exact for the double integrator with u held over dt.
        x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
        return ca.Function("F", [x, u], [ca.vertcat(x[0] + self.dt * x[1] + 0.5 * self.dt**2 * u[0], x[1] + self.dt * u[0])])

    def observation_function(self, horizon: int) -> ca.Function:
        obs = ca.SX.sym("obs", 2)
        return ca.Function("split", [obs], [obs, ca.SX.zeros(1, horizon + 1)])

    def value_input(self, x: ca.SX, ref: ca.SX) -> ca.SX:
        return x

    def reward(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX:
        return -(x[0] ** 2)

    def tracking_error(self, x: ca.SX, ref: ca.SX, ref_rate: ca.SX) -> ca.SX:
        return x

    def expert_weights(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.q, self.r, self.qn

    def bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return -1e3 * np.ones(2), 1e3 * np.ones(2), -1e3 * np.ones(1), 1e3 * np.ones(1)

    def action_function(self) -> ca.Function:
        x0, u0 = ca.SX.sym("x0", 2), ca.SX.sym("u0", 1)
        return ca.Function("action", [x0, u0], [u0])


def _riccati_first_input(model: DoubleIntegrator, x0: np.ndarray, n: int) -> np.ndarray:
    """u_0 of the finite-horizon LQR for the discretised system (backward Riccati recursion)."""
    a_c = np.array([[0.0, 1.0], [0.0, 0.0]])
    b_c = np.array([[0.0], [1.0]])
    h = model.dt
    # The zero-order-hold discretisation x+ = e^(hA) x + h (I + hA/2 + (hA)^2/6 + ...) B u (the series ends: A^2 = 0).
    ha = h * a_c
    eye = np.eye(2)
    a_d = eye + ha + ha @ ha / 2 + ha @ ha @ ha / 6 + ha @ ha @ ha @ ha / 24
    b_d = h * (eye + ha / 2 + ha @ ha / 6 + ha @ ha @ ha / 24) @ b_c
    q, r, p = np.diag(model.q), np.diag(model.r), np.diag(model.qn)
    gain = None
    for _ in range(n):
        gain = np.linalg.solve(r + b_d.T @ p @ b_d, b_d.T @ p @ a_d)
        p = q + a_d.T @ p @ (a_d - b_d @ gain)
    return -gain @ x0


@pytest.mark.parametrize("qp_solver", ["hpipm", "qpoases"])
def test_lqr_case_matches_riccati(qp_solver: str) -> None:
    model = DoubleIntegrator()
    x0 = np.array([1.0, -0.5])
    n = 20
    u_lqr = _riccati_first_input(model, x0, n)
    # Linear dynamics and a quadratic cost: one Gauss-Newton QP is exact up to the damping mu.
    solver = MpcSolver(model, MpcSettings(mode="expert", horizon=n, mu=1e-10, cold_start_iterations=1, qp_solver=qp_solver))
    result = solver.step(x0)
    assert result.success and result.iterations == 1
    np.testing.assert_allclose(result.u_plan[0], u_lqr, rtol=1e-6, atol=1e-8)
    # With damping, the SQP iterations converge to the same optimum.
    damped = MpcSolver(model, MpcSettings(mode="expert", horizon=n, mu=1e-3, cold_start_iterations=8, qp_solver=qp_solver))
    np.testing.assert_allclose(damped.step(x0).u_plan[0], u_lqr, rtol=1e-5, atol=1e-7)


def test_sqp_iterations_reduce_the_exact_objective() -> None:
    """On the nonlinear UGV problem, each damped Gauss-Newton step lowers the exact objective from a cold guess."""
    model = UGVPredictionModel()
    env = _env(path="straight")
    obs, _ = env.reset(seed=0)
    builder = CostBuilder(model, MpcSettings(mode="tdmpc"), SPEC)
    xs, us, ref, th = ca.MX.sym("x", 5, 21), ca.MX.sym("u", 2, 20), ca.MX.sym("r", model.nr, 21), ca.MX.sym("t", SPEC.n_params)
    objective = ca.Function("J", [xs, us, ref, th], [builder.objective(xs, us, ref, th)])
    theta = _theta(3)
    _, refs = ModelView(model).split_observation(obs, 20)
    costs = []
    for iterations in (1, 2, 4, 8):
        solver = _solver(cold_start_iterations=iterations, mu=1e-2)
        solver.set_value_parameters(theta)
        result = solver.step(obs)
        assert result.success
        costs.append(float(objective(result.x_plan.T, result.u_plan.T, refs.T, theta)))
        # The reported cost is the objective at the last linearisation point.
        assert np.isfinite(result.cost)
    assert all(b <= a + 1e-9 for a, b in zip(costs, costs[1:], strict=False)), costs


# ---- closed loop ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["naive", "tdmpc", "dmpc"])
def test_constraints_hold_on_every_plan(mode: str) -> None:
    """From a spread start (far from the path, moving), where the bounds are active."""
    env = _env(path="random", tau=0.6)
    solver = _solver(mode)
    obs, _ = env.reset(seed=2)
    active = 0
    for k in range(40):
        result = solver.step(obs, episode_start=k == 0)
        assert result.success, result.status
        _check_plan(solver.model, result.x_plan, result.u_plan, solver.horizon)
        assert np.all(np.abs(result.action) <= 1.0)
        active += np.any(np.isclose(np.abs(result.u_plan), solver.model.bounds()[3], atol=1e-6))
        obs, _, terminated, truncated, _ = env.step(result.action)
        if terminated or truncated:
            break
    assert active > 0  # the test exercised the input bounds


EXPERT_MAX_LATERAL_ERROR = 0.03
"""Documented bound (m) on |y_e| of Expert MPC on "curves" at tau = 0; measured 0.018 m (RMS 0.0066 m)."""


def test_expert_tracks_curves() -> None:
    env = _env(path="curves")
    solver = MpcSolver(env.unwrapped.prediction_model(), MpcSettings(mode="expert"))
    obs, _ = env.reset(seed=0)
    lateral, warm = [], []
    done, k = False, 0
    while not done:
        result = solver.step(obs, episode_start=k == 0)
        warm.append(result.warm_started)
        obs, _, terminated, truncated, info = env.step(result.action)
        lateral.append(abs(info["y_e"]))
        done, k = terminated or truncated, k + 1
    assert not terminated and solver.n_failures == 0
    assert max(lateral) < EXPERT_MAX_LATERAL_ERROR
    # A closed loop runs at RTI speed: every step after the first reuses the shifted plan.
    assert not warm[0] and all(warm[1:])


# ---- failures ---------------------------------------------------------------------------------------------------


def test_infeasible_bound_gives_a_safe_counted_failure() -> None:
    env = _env(path="straight")
    solver = _solver("naive")
    obs, _ = env.reset(seed=0)
    assert solver.step(obs, episode_start=True).success
    bad = obs.copy()
    bad[5] = 2.0  # a last command above v_max: no input can bring v back within one step
    result = solver.step(bad)
    assert not result.success and result.status in ("qp_failed", "qp_inaccurate")
    assert np.all(np.isfinite(result.action)) and np.all(np.abs(result.action) <= 1)
    assert solver.n_failures == 1
    # The warm start was dropped: the next step cold-starts.
    assert not solver.step(obs).warm_started


class _NaNRewardModel(UGVPredictionModel):
    def reward_residuals(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX:
        return super().reward_residuals(x, u, ref) * ca.sqrt(x[3] - 10.0)  # NaN for every feasible v


def test_nan_in_the_problem_gives_a_safe_counted_failure() -> None:
    env = _env(path="straight")
    obs, _ = env.reset(seed=0)
    solver = MpcSolver(_NaNRewardModel(), MpcSettings(mode="naive"))
    for k in range(3):
        result = solver.step(obs, episode_start=k == 0)
        assert not result.success and result.status in ("non_finite", "qp_failed")
        assert np.all(np.isfinite(result.action)) and np.all(np.isfinite(result.x_plan))
        obs, *_ = env.step(result.action)
    assert solver.n_failures == 3


def test_non_finite_observation_and_weights_are_refused() -> None:
    solver = _solver("tdmpc")
    obs, _ = _env().reset(seed=0)
    bad = obs.copy()
    bad[1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        solver.step(bad)
    theta = _theta()
    theta[7] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        solver.set_value_parameters(theta)
    with pytest.raises(ValueError, match="shape"):
        solver.set_value_parameters(theta[:-1])


# ---- warm starts ------------------------------------------------------------------------------------------------


def test_unrelated_observation_gets_the_fresh_solver_answer() -> None:
    used = _solver("tdmpc")
    env = _env(path="curves")
    obs, _ = env.reset(seed=0)
    for k in range(15):
        obs, *_ = env.step(used.step(obs, episode_start=k == 0).action)
    other, _ = _env(path="random").reset(seed=5)
    fresh = _solver("tdmpc").step(other)
    again = used.step(other)  # same env_index, no episode_start: the stale plan must not be used
    assert not again.warm_started
    np.testing.assert_allclose(again.action, fresh.action, atol=1e-12)
    np.testing.assert_allclose(again.x_plan, fresh.x_plan, atol=1e-12)
    # After pickling (as a policy save/load does) the solver answers as a fresh one too.
    restored = pickle.loads(pickle.dumps(used))
    np.testing.assert_allclose(restored.step(other).action, fresh.action, atol=1e-12)
    np.testing.assert_array_equal(restored.value_parameters, used.value_parameters)


def test_warm_starts_are_per_env_and_dropped_at_episode_start() -> None:
    solver = _solver("tdmpc", sqp_iterations=1, cold_start_iterations=4)
    envs = [_env(path="curves"), _env(path="tight_turn")]
    obs = [e.reset(seed=0)[0] for e in envs]
    for k in range(6):
        for i, e in enumerate(envs):
            result = solver.step(obs[i], env_index=i, episode_start=k == 0)
            assert result.warm_started == (k > 0)
            assert result.iterations == (1 if k > 0 else 4)
            obs[i], *_ = e.step(result.action)
    assert not solver.step(obs[0], env_index=0, episode_start=True).warm_started
    assert solver.step(obs[1], env_index=1).warm_started
    solver.reset()
    assert not solver.step(obs[1], env_index=1).warm_started


def test_cold_start_matches_a_warm_rti_step() -> None:
    """cold_start_iterations are enough: a cold start on a closed-loop state plans as the warm RTI step does."""
    solver = _solver("tdmpc")
    obs, _ = _drive(solver, 40)
    warm = solver.step(obs)
    cold = _solver("tdmpc").step(obs)
    assert warm.warm_started and not cold.warm_started
    # One RTI step is not converged either (more cold iterations move further from it), hence the tolerance.
    np.testing.assert_allclose(cold.action, warm.action, atol=0.03)


def test_a_failed_warm_step_falls_back_to_the_shifted_plan() -> None:
    solver = _solver("tdmpc")
    obs, previous = _drive(solver, 5)
    solver._steps["tdmpc"].theta[0] = np.nan  # a poisoned weight (set_value_parameters refuses it)
    result = solver.step(obs)
    assert result.warm_started and not result.success and solver.n_failures == 1
    np.testing.assert_allclose(result.u_plan, np.vstack([previous.u_plan[1:], previous.u_plan[-1:]]), atol=1e-12)
    view = ModelView(solver.model)
    x0, _ = view.split_observation(obs, 20)
    np.testing.assert_allclose(result.action, view.action_from_plan(x0, result.u_plan[0]), atol=1e-12)


class _CasadiOnlyModel(UGVPredictionModel):
    """The UGV model without its one numpy form (the value input): the solver's view derives it from the CasADi maps,
    as it does the others for every packaged robot."""

    value_input_from_obs = None


@pytest.mark.parametrize("mode", ["tdmpc", "dmpc"])
def test_a_model_without_numpy_forms_plans_and_falls_back_as_the_full_one(mode: str) -> None:
    full, bare = _solver(mode), MpcSolver(_CasadiOnlyModel(), MpcSettings(mode=mode), SPEC)
    bare.set_value_parameters(_theta())
    env = _env(path="curves", tau=0.6)
    obs, _ = env.reset(seed=0)
    for k in range(25):
        a, b = full.step(obs, episode_start=k == 0), bare.step(obs, episode_start=k == 0)
        assert a.success and a.warm_started == (k > 0)
        assert (a.warm_started, a.iterations, a.success) == (b.warm_started, b.iterations, b.success)
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.u_plan, b.u_plan)
        obs, *_ = env.step(a.action)
    for solver in (full, bare):  # a poisoned weight: the shifted plan's action, through the derived numpy map too
        solver._steps[mode].theta[0] = np.nan
    a, b = full.step(obs), bare.step(obs)
    assert not a.success and not b.success and a.warm_started and b.warm_started
    np.testing.assert_allclose(a.action, b.action, atol=1e-12)
    other, _ = _env(path="random").reset(seed=5)
    assert not full.step(other).warm_started and not bare.step(other).warm_started
    with pytest.raises(ValueError, match="shape"):
        bare.step(obs[:-3])


# ---- modes, settings, QP solvers ---------------------------------------------------------------------------------


def test_mode_switching_and_refusals() -> None:
    solver = _solver("tdmpc")
    obs, _ = _env().reset(seed=0)
    actions = {}
    for mode in ("expert", "naive", "dmpc", "tdmpc"):
        solver.mode = mode
        assert solver.mode == mode == solver.settings.mode
        actions[mode] = solver.step(obs).action
    np.testing.assert_allclose(actions["tdmpc"], _solver("tdmpc").step(obs).action, atol=1e-12)
    with pytest.raises(ValueError, match="naive"):
        solver.mode = "mpc"
    sparse = MpcSolver(UGVPredictionModel(reward="sparse"), MpcSettings(mode="dmpc"), SPEC)
    with pytest.raises(ValueError, match="not differentiable"):
        sparse.mode = "tdmpc"
    assert sparse.mode == "dmpc"
    with pytest.raises(ValueError, match="value_spec"):
        MpcSolver(UGVPredictionModel(), MpcSettings(mode="dmpc"))


def test_new_weights_change_the_plan_without_rebuilding() -> None:
    solver = _solver("tdmpc")
    obs, _ = _env().reset(seed=0)
    first = solver.step(obs).action
    fn = solver._steps["tdmpc"]
    solver.set_value_parameters(_theta(9))
    second = solver.step(obs).action
    assert solver._steps["tdmpc"] is fn
    assert not np.allclose(first, second)
    np.testing.assert_allclose(second, MpcSolver(solver.model, solver.settings, SPEC).step(obs).action, atol=0.5)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("mode", "lqr", "naive"),
        ("qp_solver", "gurobi", "hpipm"),
        ("value_curvature", "exact", "gauss_newton"),
        ("horizon", 0, ">= 1"),
        ("sqp_iterations", 0, ">= 1"),
        ("mu", 0.0, "> 0"),
        ("gamma", 1.5, r"\(0, 1\]"),
        ("reward_weight", -1.0, ">= 0"),
        ("input_damping", -0.1, ">= 0"),
    ],
)
def test_bad_settings_name_the_allowed_values(field: str, value: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        replace(MpcSettings(), **{field: value})


@pytest.mark.parametrize("mode", ["naive", "tdmpc", "dmpc"])
def test_input_damping_adds_to_the_input_diagonal_only(mode: str) -> None:
    # Levenberg-Marquardt damping changes the QP's Hessian, never its gradient or the objective.
    model = UGVPredictionModel()
    nx, nu, n = model.nx, model.nu, 6
    rng = np.random.default_rng(0)
    point = [rng.normal(size=n * (nx + nu) + nx) * 0.3, rng.normal(size=nx) * 0.3, rng.normal(size=(model.nr, n + 1)) * 0.3]

    def qp(damping: float) -> list[np.ndarray]:
        solver = MpcSolver(model, MpcSettings(mode=mode, horizon=n, input_damping=damping), SPEC)
        return [np.array(out) for out in solver.build_qp_data_function()(*point, _theta(), NO_PARAMS)]

    plain, damped = qp(0.0), qp(0.25)
    expected = np.zeros(n * (nx + nu) + nx)
    for k in range(n):
        expected[k * (nx + nu) + nx : (k + 1) * (nx + nu)] = 0.25  # the inputs of stage k in [x0 u0 x1 u1 ... xN]
    np.testing.assert_allclose(damped[0] - plain[0], np.diag(expected), atol=1e-12)
    for before, after in zip(plain[1:], damped[1:], strict=True):  # g, a, gap, lbx, ubx, cost
        np.testing.assert_array_equal(before, after)


def test_variable_bounds_repeat_the_model_bounds_on_every_stage() -> None:
    model = UGVPredictionModel(preview_steps=4)
    lb, ub = MpcSolver(model, MpcSettings(mode="expert", horizon=4)).variable_bounds()
    x_lb, x_ub, u_lb, u_ub = model.bounds()
    nz = model.nx + model.nu
    assert lb.shape == ub.shape == (4 * nz + model.nx,)
    for k in range(4):  # [x0 u0 x1 u1 ... x4]
        np.testing.assert_array_equal(lb[k * nz : (k + 1) * nz], np.concatenate([x_lb, u_lb]))
        np.testing.assert_array_equal(ub[k * nz : (k + 1) * nz], np.concatenate([x_ub, u_ub]))
    np.testing.assert_array_equal(lb[4 * nz :], x_lb)
    np.testing.assert_array_equal(ub[4 * nz :], x_ub)


class _UnboundedModel(DoubleIntegrator):
    def bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return -np.inf * np.ones(2), np.inf * np.ones(2), -np.ones(1), np.ones(1)


def test_infinite_bounds_are_refused() -> None:
    solver = MpcSolver(_UnboundedModel(), MpcSettings(mode="expert", horizon=5))
    with pytest.raises(ValueError, match="finite"):
        solver.variable_bounds()


def test_cold_plan_rolls_x0_out_with_zero_input() -> None:
    model = UGVPredictionModel()
    solver = MpcSolver(model, MpcSettings(mode="expert"))
    x0 = np.array([0.1, -0.2, 0.3, 0.8, 0.5])
    xs, us = solver.cold_plan(x0)
    assert xs.shape == (21, model.nx) and us.shape == (20, model.nu)
    np.testing.assert_array_equal(us, 0.0)
    f_d = model.discrete_dynamics()
    expected = [x0]
    for _ in range(20):
        expected.append(np.array(f_d(expected[-1], np.zeros(model.nu))).ravel())
    np.testing.assert_allclose(xs, np.array(expected), rtol=1e-13, atol=1e-13)
    again, _ = solver.cold_plan(x0)
    assert again is not xs  # new arrays, not views of the solver's buffers
    with pytest.raises(ValueError, match="shape"):
        solver.cold_plan(x0[:3])


def test_building_a_qpoases_controller_prints_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    # qpOASES prints its licence banner through CasADi's stream on every build unless the build silences it.
    solver = MpcSolver(DoubleIntegrator(), MpcSettings(mode="expert", horizon=5, qp_solver="qpoases"))
    assert solver.step(np.array([1.0, 0.0])).success
    assert capsys.readouterr().out == ""


def test_horizon_beyond_the_preview_is_refused() -> None:
    with pytest.raises(ValueError, match="1..20"):
        MpcSolver(UGVPredictionModel(preview_steps=20), MpcSettings(mode="expert", horizon=25))


@pytest.mark.parametrize("qp_solver", QP_SOLVERS)
def test_every_offered_qp_solver_agrees_with_qpoases(qp_solver: str) -> None:
    """The same three cold-start SQP iterations with every plugin; qpOASES (active set) is the reference.

    The tail inputs are ill-conditioned (the rank-one value curvature plus mu), where HPIPM's interior point stops
    about 1e-3 away; the first input, the one applied, agrees more closely.
    """
    env = _env(path="random")
    obs, _ = env.reset(seed=4)
    reference = _solver("tdmpc", qp_solver="qpoases").step(obs)
    result = _solver("tdmpc", qp_solver=qp_solver).step(obs)
    assert result.success, result.status
    _check_plan(UGVPredictionModel(), result.x_plan, result.u_plan, 20)
    np.testing.assert_allclose(result.u_plan, reference.u_plan, atol=5e-3)
    np.testing.assert_allclose(result.action, reference.action, atol=1e-4)
