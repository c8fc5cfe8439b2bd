"""Identifiable model parameters: the UGV's lagged model, the robust fit (sb3_dvmpc.identification), the MPC's
parameter input and DVMPC's online identification."""

from __future__ import annotations

import pickle

import casadi as ca
import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from stable_baselines3.common.logger import configure

from cartpole_envs.model import CartPoleParams, nominal_step
from cartpole_envs.model import plant_step as cartpole_plant_step
from cartpole_envs.prediction import CartPolePredictionModel, LaggedCartPolePredictionModel
from cartpole_envs.swingup_env import CartPoleSwingUpEnv
from sb3_dvmpc import DVMPC
from sb3_dvmpc.gate import ActorGate
from sb3_dvmpc.identification import ParameterIdentifier
from sb3_dvmpc.mpc import ModelParameter, MpcSettings, MpcSolver
from sb3_dvmpc.mpc.interface import ModelView, check_prediction_model
from ugv_envs.model import UnicycleParams, lag_deficit, lagged_unicycle_step, plant_step, unicycle_step
from ugv_envs.prediction import LaggedUGVPredictionModel, UGVPredictionModel
from ugv_envs.tracking_env import UGVPathTrackingEnv

P = UnicycleParams()
CARTPOLE = CartPoleParams()


def random_walk(env: gym.Env, steps: int, noise: float, seed: int = 0) -> tuple[np.ndarray, ...]:
    """``(obs, action, next_obs)`` of a random walk of the normalised action (steps of ``noise``), reset at episode
    ends."""
    rng = np.random.default_rng(seed)
    rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    obs, _ = env.reset(seed=seed)
    action = np.zeros(env.action_space.shape)
    for _ in range(steps):
        action = np.clip(action + rng.normal(0.0, noise, action.shape), -1.0, 1.0)
        nxt, _, terminated, truncated, _ = env.step(action)
        rows.append((obs, action.copy(), nxt))
        obs = env.reset()[0] if terminated or truncated else nxt
    return tuple(np.array(col, dtype=float) for col in zip(*rows, strict=True))


def transitions(tau: float, steps: int = 400) -> tuple[np.ndarray, ...]:
    """The UGV's random walk of the commands (within the acceleration limits, but at a reset)."""
    return random_walk(UGVPathTrackingEnv(path="random", turn_time_constant=tau), steps, 0.1)


# ---- the lagged model -------------------------------------------------------------------------------------------


def test_lag_deficit_is_the_lag_ode_solution() -> None:
    # d = omega - (w_cmd + alpha t) obeys dd/dt = -d / tau - alpha, from d(0) = d0; tau = 0: no lag at all.
    d0, alpha, tau = 0.3, -1.2, 0.6
    assert lag_deficit(0.0, d0, alpha, tau) == pytest.approx(d0)
    h = 1e-6
    rate = (lag_deficit(0.05 + h, d0, alpha, tau) - lag_deficit(0.05 - h, d0, alpha, tau)) / (2 * h)
    assert rate == pytest.approx(-lag_deficit(0.05, d0, alpha, tau) / tau - alpha, rel=1e-7)
    assert lag_deficit(0.1, d0, alpha, 0.0) == 0.0
    # CasADi and numpy agree, at tau = 0 too (the branch not taken must stay finite).
    t, d, a, s = (ca.SX.sym(n) for n in "tdas")
    f = ca.Function("d", [t, d, a, s], [lag_deficit(t, d, a, s)])
    for tau_k in (0.0, 0.2, 1.0):
        assert float(f(0.1, d0, alpha, tau_k)) == pytest.approx(lag_deficit(0.1, d0, alpha, tau_k), abs=1e-15)


def test_lagged_step_is_the_nominal_step_at_tau_zero_and_the_plant_at_tau() -> None:
    x = np.array([0.1, -0.2, 0.3, 0.5, 0.4, 0.25])  # the last: the rate 0.25 rad/s above the command
    u = np.array([0.3, -1.0])
    step = ca.Function("F", [sx := ca.SX.sym("x", 6), su := ca.SX.sym("u", 2), st := ca.SX.sym("t")],
                       [lagged_unicycle_step(sx, su, st, P)])  # fmt: skip
    at_zero = np.asarray(step(x, u, 0.0)).ravel()
    np.testing.assert_allclose(at_zero[:5], unicycle_step(x[:5], u, P), rtol=0, atol=1e-15)
    assert at_zero[5] == 0.0
    # The plant (10 RK4 sub-steps of the lag ODE) from the same state and command ramp.
    z = np.array([0.1, -0.2, 0.3, 0.5, 0.4 + 0.25])
    z_next, ramp = plant_step(z, 0.4, 0.5 + 0.3 * P.dt, 0.4 - 1.0 * P.dt, P, 0.6)
    lagged = np.asarray(step(x, u, 0.6)).ravel()
    np.testing.assert_allclose(lagged[:4], z_next[:4], atol=1e-6)
    assert lagged[4] == pytest.approx(ramp)
    assert lagged[4] + lagged[5] == pytest.approx(z_next[4], abs=1e-6)  # command + lag = the measured rate


def test_lagged_model_passes_the_contract_and_declares_its_lag() -> None:
    model = LaggedUGVPredictionModel()
    check_prediction_model(model)
    (spec,) = ModelView(model).model_parameters
    assert (spec.name, spec.prior, spec.lower, spec.upper) == ("turn_time_constant", 0.0, 0.0, 2.0)
    assert model != UGVPredictionModel() and model == LaggedUGVPredictionModel()


def test_at_the_prior_the_lagged_mpc_plans_as_the_nominal_one() -> None:
    # The paper's setting is unchanged until identification moves the lag: the same actions on a lagging plant.
    actions = {}
    for name, model in (("nominal", UGVPredictionModel()), ("lagged", LaggedUGVPredictionModel())):
        solver = MpcSolver(model, MpcSettings(mode="naive", horizon=10))
        env = UGVPathTrackingEnv(path="curves", turn_time_constant=0.6)
        obs, _ = env.reset(seed=0)
        out = []
        for k in range(40):
            a = solver.step(obs, episode_start=k == 0).action
            out.append(a)
            obs = env.step(a)[0]
        actions[name] = np.array(out)
    np.testing.assert_allclose(actions["lagged"], actions["nominal"], rtol=0, atol=1e-9)


def test_the_mpc_takes_parameters_without_a_rebuild_and_pickles_them() -> None:
    solver = MpcSolver(LaggedUGVPredictionModel(), MpcSettings(mode="naive", horizon=10))
    env = UGVPathTrackingEnv(path="random", turn_time_constant=0.6)
    obs, _ = env.reset(seed=1)
    for k in range(20):  # into the path, where the rate lags a changing command
        obs = env.step(solver.step(obs, episode_start=k == 0).action)[0]
    prior = solver.step(obs, episode_start=True).x_plan
    steps = dict(solver._steps)
    solver.set_model_parameters(np.array([0.6]))
    lagged = solver.step(obs, episode_start=True).x_plan
    assert solver._steps == steps  # the same functions: new numbers only
    assert np.all(prior[1:, 5] == 0.0) and np.all(lagged[1:, 5] < -0.5)  # the lag: gone at once, or decaying
    assert np.max(np.abs(lagged[:, 2] - prior[:, 2])) > 0.1  # so the heading turns later
    copy = pickle.loads(pickle.dumps(solver))
    np.testing.assert_array_equal(copy.model_parameters, [0.6])
    np.testing.assert_allclose(copy.step(obs, episode_start=True).x_plan, lagged, atol=1e-12)
    for bad in (np.array([np.nan]), np.array([2.5]), np.array([-0.1]), np.array([0.1, 0.2])):
        with pytest.raises(ValueError, match="turn_time_constant|parameters"):
            solver.set_model_parameters(bad)
    np.testing.assert_array_equal(solver.model_parameters, [0.6])


# ---- the contract's checks --------------------------------------------------------------------------------------


class _NoResidual(LaggedUGVPredictionModel):
    identification_residual = None


class _WrongAtPrior(LaggedUGVPredictionModel):
    def discrete_dynamics(self) -> ca.Function:  # the lagged model at 0.3 s, not at its prior 0
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", 2)
        return ca.Function("F", [x, u], [self.parametric_dynamics()(x, u, 0.3)])


class _BadParameter(LaggedUGVPredictionModel):
    model_parameters = ({"name": "tau", "prior": 3.0, "lower": 0.0, "upper": 2.0},)


def test_the_contract_names_what_a_parametric_model_lacks() -> None:
    with pytest.raises(TypeError, match="identification_residual"):
        check_prediction_model(_NoResidual())
    with pytest.raises(ValueError, match="at the priors differs from discrete_dynamics"):
        check_prediction_model(_WrongAtPrior())
    with pytest.raises(ValueError, match="prior=3.0.*lower <= prior <= upper"):
        check_prediction_model(_BadParameter())
    with pytest.raises(ValueError, match="identifier"):
        ModelParameter("not a name", 0.0, 0.0, 1.0)


# ---- the fit ----------------------------------------------------------------------------------------------------


def test_the_residual_is_zero_at_the_true_lag() -> None:
    obs, act, nxt = transitions(0.6)
    ident = ParameterIdentifier(LaggedUGVPredictionModel())
    r_true, _ = ident.residuals(obs, act, nxt, np.array([0.6]))
    r_prior, _ = ident.residuals(obs, act, nxt, np.array([0.0]))
    # Exact but where a reset's jump to the start's rates exceeded the acceleration limit (a few rows).
    assert np.mean(np.abs(r_true) < 1e-6) > 0.9
    assert np.median(np.abs(r_prior)) > 0.05


@pytest.mark.parametrize("tau", [0.2, 1.0])
def test_the_fit_finds_the_lag_from_the_prior_in_capped_steps(tau: float) -> None:
    obs, act, nxt = transitions(tau)
    ident = ParameterIdentifier(LaggedUGVPredictionModel())
    p, moves = np.array([0.0]), []
    for _ in range(8):
        result = ident.fit(obs, act, nxt, p)
        moves.append(abs(result.params[0] - p[0]))
        p = result.params
    assert p[0] == pytest.approx(tau, rel=1e-3)
    assert max(moves) <= ident.max_step * 1.0 + 1e-12  # never more than the cap (scale 1 s) per update
    assert result.status == "unchanged"  # converged: no further update is applied


def test_outliers_and_non_finite_rows_do_not_move_the_fit() -> None:
    obs, act, nxt = transitions(0.6)
    nxt = nxt.copy()
    rng = np.random.default_rng(1)
    nxt[rng.choice(len(nxt), len(nxt) // 10, replace=False), 4] += rng.normal(0.0, 1.0, len(nxt) // 10)  # 10% outliers
    obs = obs.copy()
    obs[:7, 0] = np.nan
    ident = ParameterIdentifier(LaggedUGVPredictionModel())
    result = ident.fit(obs, act, nxt, np.array([0.5]))
    assert result.status == "updated" and result.dropped == 7
    assert result.params[0] == pytest.approx(0.6, rel=0.02)
    nan_all = np.full_like(obs, np.nan)
    assert ident.fit(nan_all, act, nxt, np.array([0.5])).status == "too_few"


def test_an_unexcited_lag_keeps_its_value() -> None:
    # A straight path at the reference's speed from a zero error: the rate and the command stay 0, every lag
    # predicts the same, and the fit keeps what it had (the prior here, and an identified value likewise).
    env = UGVPathTrackingEnv(path="straight", turn_time_constant=0.6)
    obs, _ = env.reset(options={"start_error": [0.0, 0.0, 0.0, 0.5, 0.0]})
    action = np.array([(0.5 - 0.25) / 0.75, 0.0])  # v_cmd = 0.5 m/s, omega_cmd = 0
    rows = []
    for _ in range(200):
        nxt = env.step(action)[0]
        rows.append((obs, action, nxt))
        obs = nxt
    batch = [np.array(c) for c in zip(*rows, strict=True)]
    ident = ParameterIdentifier(LaggedUGVPredictionModel())
    for start in (0.0, 0.8):
        result = ident.fit(*batch, np.array([start]))
        assert result.status == "unexcited" and result.params[0] == start
        assert result.information[0] == 0.0


def test_bad_identifier_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="max_step=0"):
        ParameterIdentifier(LaggedUGVPredictionModel(), max_step=0)
    with pytest.raises(ValueError, match="declares no model_parameters"):
        ParameterIdentifier(UGVPredictionModel())


# ---- DVMPC --------------------------------------------------------------------------------------------------------


def make_model(tau: float = 1.0, **kwargs) -> DVMPC:
    env = gym.make("ugv_envs:UGV/PathTracking-v0", turn_time_constant=tau, model_turn_lag=True, max_episode_steps=100)
    defaults = dict(learning_starts=50, batch_size=32, seed=0, gate_every=0, identify_every=100,
                    policy_kwargs={"net_arch": [16, 16]})  # fmt: skip
    return DVMPC("MpcPolicy", env, **{**defaults, **kwargs})


def test_dvmpc_identifies_the_lag_logs_it_and_saves_it(tmp_path) -> None:
    model = make_model(tau=1.0)  # the wrong prior 0 against the true 1 s
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    model.learn(700, log_interval=1)
    tau = float(model.policy.model_parameters[0])
    assert tau == pytest.approx(1.0, rel=0.1)
    assert model.identification_counts["updated"] >= 5  # capped: 0.2 s per update
    logged = pd.read_csv(tmp_path / "log" / "progress.csv")["model/turn_time_constant"].dropna().to_numpy()
    assert logged[0] < logged[-1] and np.all(np.diff(logged) >= 0)  # it climbs from the prior, as logged
    np.testing.assert_array_equal(model.policy.solver.model_parameters, [tau])
    model.save(tmp_path / "m.zip")
    loaded = DVMPC.load(tmp_path / "m.zip")
    np.testing.assert_array_equal(loaded.policy.solver.model_parameters, [tau])
    assert loaded.identifier is not None
    clone = model.policy.clone("naive")
    np.testing.assert_array_equal(clone.solver.model_parameters, [tau])


def test_identification_off_plans_at_the_prior() -> None:
    model = make_model(identify=False)
    model.learn(300)
    assert model.identifier is None
    np.testing.assert_array_equal(model.policy.model_parameters.numpy(), [0.0])
    with pytest.raises(ValueError, match="identify_every=0"):
        make_model(identify_every=0)


def test_the_gate_measures_its_incumbent_again_under_new_model_parameters() -> None:
    model = make_model()
    gate = ActorGate(gym.make("ugv_envs:UGV/PathTracking-v0", turn_time_constant=1.0, max_episode_steps=20), 2, seed=5)
    gate.decide(model.policy, 0)
    after_first = gate.env_steps
    gate.decide(model.policy, 1)
    assert gate.env_steps - after_first == after_first / 2  # the candidate alone
    model.policy.set_model_parameters(np.array([1.0]))
    before = gate.env_steps
    gate.decide(model.policy, 2)
    assert gate.env_steps - before == after_first  # incumbent and candidate, with the new lag
    np.testing.assert_array_equal(gate.evaluator.model_parameters.numpy(), [1.0])


# ---- the cart-pole's actuator lag ---------------------------------------------------------------------------------


def cartpole_transitions(tau: float, steps: int = 300) -> tuple[np.ndarray, ...]:
    return random_walk(CartPoleSwingUpEnv(force_time_constant=tau), steps, 0.3)


def test_the_cartpole_lag_model_is_nominal_at_zero_and_the_plant_at_tau() -> None:
    model = LaggedCartPolePredictionModel()
    check_prediction_model(model)
    step = model.parametric_dynamics()
    x, u = np.array([0.1, 0.2, 2.5, -1.0, 3.0]), np.array([-4.0])  # the actuator at 3 N, commanded to -4 N
    at_zero = np.asarray(step(x, u, 0.0)).ravel()
    np.testing.assert_allclose(at_zero[:4], nominal_step(x[:4], u, CARTPOLE), rtol=0, atol=1e-15)
    assert at_zero[4] == 0.0  # unused at tau = 0: held at 0, decoupled
    z_next, force = cartpole_plant_step(x[:4], 3.0, -4.0, CARTPOLE, 0.1)
    lagged = np.asarray(step(x, u, 0.1)).ravel()
    np.testing.assert_allclose(lagged[:4], z_next, atol=1e-5)  # RK4 at the stages against the plant's sub-steps
    assert lagged[4] == pytest.approx(force, abs=1e-12)


@pytest.mark.parametrize("tau", [0.1, 0.2])
def test_the_cartpole_lag_is_identified(tau: float) -> None:
    ident = ParameterIdentifier(LaggedCartPolePredictionModel())
    batch, p = cartpole_transitions(tau), np.array([0.0])
    for _ in range(4):
        p = ident.fit(*batch, p).params
    assert p[0] == pytest.approx(tau, rel=1e-3)


def test_at_the_prior_the_lagged_cartpole_mpc_plans_as_the_nominal_one() -> None:
    actions = {}
    for name, model in (("nominal", CartPolePredictionModel()), ("lagged", LaggedCartPolePredictionModel())):
        solver = MpcSolver(model, MpcSettings(mode="naive", horizon=20))
        env = CartPoleSwingUpEnv(force_time_constant=0.2)
        obs, _ = env.reset(seed=0)
        out = []
        for k in range(40):
            out.append(solver.step(obs, episode_start=k == 0).action)
            obs = env.step(out[-1])[0]
        actions[name] = np.array(out)
    np.testing.assert_allclose(actions["lagged"], actions["nominal"], rtol=0, atol=1e-9)
    env = gym.make("cartpole_envs:CartPole/SwingUp-v0", model_force_lag=True)
    assert isinstance(env.unwrapped.prediction_model(), LaggedCartPolePredictionModel)


def test_the_identification_options_reach_the_fit() -> None:
    model = make_model(tau=1.0, identify_batch_size=64, identify_kwargs={"max_step": 0.05})
    assert model.identifier.max_step == 0.05
    model.learn(150)  # one update, at 100 steps
    assert float(model.policy.model_parameters[0]) == pytest.approx(0.05)  # capped at 0.05 s, not the default 0.2
    obs, actions, next_obs = model.identification_batch(model.identify_batch_size)
    assert obs.shape == (64, model.policy.prediction_model.obs_dim) and actions.shape == (64, 2)
    np.testing.assert_array_equal(actions, model.policy.unscale_action(actions))  # the env's actions (a [-1, 1] box)
    with pytest.raises(ValueError, match="max_step=-1"):
        make_model(identify_kwargs={"max_step": -1})


def test_the_lagged_shift_reads_its_state_from_the_next_observation_and_keeps_the_rest() -> None:
    from robot_common import with_measured_state

    x, o_prev, o_next = ca.SX.sym("x", 3, 4), ca.SX.sym("obs_prev", 2), ca.SX.sym("obs_next", 2)
    nominal = ca.Function("shift", [x, o_prev, o_next], [ca.horzcat(x[:, 1:], x[:, -1])])  # drop the first column
    shift = with_measured_state(nominal, 3, 2, 4, index=2, measured=lambda o: o[0] - o[1])
    plan = np.arange(12.0).reshape(3, 4)  # (nx, n_states)
    out = np.array(shift(plan, np.zeros(2), np.array([5.0, 1.5])))
    expected = np.hstack([plan[:, 1:], plan[:, -1:]])
    expected[2, 0] = 3.5  # 5.0 - 1.5: the measured lag, not the shifted plan's 9.0
    np.testing.assert_array_equal(out, expected)
