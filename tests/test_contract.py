"""The robot contract (sb3_dvmpc.mpc.interface): a robot that gives only the required members plans and trains in
every value mode, and the numpy forms the view derives from the CasADi maps equal the packaged robots' own."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
import torch as th

from cartpole_envs.prediction import CartPolePredictionModel
from sb3_dvmpc import DVMPC
from sb3_dvmpc.mpc import MpcSettings, MpcSolver, check_prediction_model
from sb3_dvmpc.mpc.interface import REQUIRED_MEMBERS, ModelView
from ugv_envs.prediction import UGVPredictionModel

DT = 0.1
_X, _U = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
STEP = ca.Function("F", [_X, _U], [ca.vertcat(_X[0] + DT * _X[1] + DT**2 / 2 * _U[0], _X[1] + DT * _U[0])])
REWARD = ca.Function("r", [_X, _U], [-_X[0] ** 2 - 0.1 * _X[1] ** 2 - 0.01 * _U[0] ** 2])


class PointMass:
    """A point mass on a rail (position, speed; force), with the required members only."""

    nx, nu, nr, n_value, dt, max_horizon = 2, 1, 0, 2, DT, 20

    def discrete_dynamics(self) -> ca.Function:
        return STEP

    def observation_function(self, horizon: int) -> ca.Function:
        return ca.Function("obs", [_X], [_X, ca.SX(0, horizon + 1)])

    def value_input(self, x: ca.SX, ref: ca.SX) -> ca.SX:
        return x

    def reward(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX:
        return REWARD(x, u)

    def bounds(self) -> tuple[list[float], ...]:
        return [-5.0, -3.0], [5.0, 3.0], [-1.0], [1.0]

    def action_function(self) -> ca.Function:
        return ca.Function("act", [_X, _U], [_U])


class PointMassEnv(gym.Env):
    observation_space = gym.spaces.Box(np.float32([-5, -3]), np.float32([5, 3]))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def prediction_model(self) -> PointMass:
        return PointMass()

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.state = np.array([self.np_random.uniform(-4, 4), 0.0])
        return self.state.astype(np.float32), {}

    def step(self, action):
        a = np.clip(action, -1.0, 1.0)
        reward, self.state = float(REWARD(self.state, a)), np.clip(STEP(self.state, a).full().ravel(), -5, 5)
        return self.state.astype(np.float32), reward, False, False, {}


def test_the_required_part_is_small_and_named() -> None:
    assert sorted(REQUIRED_MEMBERS) == sorted(["nx", "nu", "nr", "n_value", "dt", "max_horizon", "discrete_dynamics",
                                               "observation_function", "value_input", "reward", "bounds",
                                               "action_function"])  # fmt: skip
    check_prediction_model(PointMass())
    view = ModelView(PointMass())
    assert view.reward_is_differentiable and view.mirror_obs is None and view.value_input_goal is None
    assert not view.has("dynamics") and view.obs_dim == 2


def test_the_derived_numpy_forms_by_hand() -> None:
    view = ModelView(PointMass())
    x0, ref = view.split_observation(np.array([1.5, -0.5]), 4)
    np.testing.assert_array_equal(x0, [1.5, -0.5])
    assert ref.shape == (5, 0)
    np.testing.assert_array_equal(view.action_from_plan(x0, np.array([0.25])), [0.25])
    np.testing.assert_array_equal(view.safe_action(x0), [0.0])  # the input nearest zero within the bounds
    batch = np.array([[[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]], dtype=np.float32)  # (1, 3, obs_dim)
    out = view.value_input_from_obs(batch)
    assert out.shape == (1, 3, 2) and out.dtype == np.float32
    np.testing.assert_array_equal(out, batch)
    tensor = view.value_input_from_obs(th.as_tensor(batch[0]))
    assert isinstance(tensor, th.Tensor) and tensor.dtype == th.float32
    np.testing.assert_array_equal(tensor.numpy(), batch[0])
    shifted = view.shift_function(3)(np.arange(6.0).reshape(2, 3), np.zeros(2), np.ones(2))
    np.testing.assert_array_equal(np.asarray(shifted), np.arange(6.0).reshape(2, 3))  # a fixed frame
    with pytest.raises(ValueError, match=r"expected \(2,\)"):
        view.split_observation(np.zeros(3), 4)


ROBOTS = [UGVPredictionModel(), CartPolePredictionModel(), CartPolePredictionModel(value_energy=False)]


@pytest.mark.parametrize("model", ROBOTS, ids=["ugv", "cartpole", "cartpole_five"])
def test_the_robots_write_each_map_once_and_their_value_input_equals_the_derived_one(model) -> None:
    """The packaged robots give no numpy twin of a CasADi map: the view derives them. Their one numpy/torch form, the
    critic's value input, equals the one derived from observation_function and value_input."""
    class Bare(type(model)):  # the same robot without its value input form
        value_input_from_obs = None

    bare = Bare.__new__(Bare)
    bare.__dict__.update(model.__dict__)
    own, derived = ModelView(model), ModelView(bare)
    assert not any(own.has(name) for name in ("split_observation", "action_from_plan"))
    assert own.has("value_input_from_obs") and not derived.has("value_input_from_obs")
    env_id = "ugv_envs:UGV/PathTracking-v0" if isinstance(model, UGVPredictionModel) else "cartpole_envs:CartPole/SwingUp-v0"
    env = gym.make(env_id)
    obs, _ = env.reset(seed=3)
    rows = []
    for _ in range(20):
        rows.append(obs)
        obs, *_ = env.step(env.action_space.sample())
    rows = np.array(rows)
    np.testing.assert_allclose(own.value_input_from_obs(rows), derived.value_input_from_obs(rows), rtol=0, atol=1e-6)
    tensor = th.as_tensor(rows)
    a, b = own.value_input_from_obs(tensor), derived.value_input_from_obs(tensor)
    assert isinstance(b, th.Tensor) and b.dtype == tensor.dtype
    np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-6)


@pytest.mark.parametrize("mode", ["tdmpc", "dmpc"])
def test_a_robot_with_the_required_members_only_trains(mode: str, tmp_path: Path) -> None:
    env = PointMassEnv()
    with pytest.warns(UserWarning, match="PointMass names no value_input_goal"):
        model = DVMPC("MpcPolicy", env, seed=0, learning_starts=50, gate_every=0, policy_kwargs={"mode": mode})
    model.learn(200)
    assert model.num_timesteps == 200 and model.policy.solver.n_failures == 0
    np.testing.assert_allclose(model.policy.value_input_offset, [0.0, 0.0], atol=1e-6)  # derived from the reward
    obs, _ = env.reset(seed=1)
    model.policy.reset()  # drop the training's warm start: the loaded copy starts cold
    action, _ = model.predict(obs, deterministic=True)
    assert np.all(np.abs(action) <= 1.0)
    model.save(tmp_path / "pm.zip")
    loaded = DVMPC.load(tmp_path / "pm.zip", env=PointMassEnv())
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], action)


class PointMassResiduals(PointMass):
    def reward_residuals(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX:
        return ca.vertcat(x[0], np.sqrt(0.1) * x[1], 0.1 * u[0])  # reward == -|rho|^2


def _final_states(model, steps: int = 150) -> np.ndarray:
    solver = MpcSolver(model, MpcSettings(mode="naive", horizon=20))
    state, states = np.array([2.0, 0.0]), []
    for _ in range(steps):
        result = solver.step(state)
        assert result.success
        state = STEP(state, result.action).full().ravel()
        states.append(state)
    return np.array(states[-50:])


def test_the_reward_residuals_give_the_curvature_that_brings_the_mass_to_rest() -> None:
    # Without residuals the reward's curvature is the rank-one Gauss-Newton form g g^T / (2 c) of c = -r: the QP has
    # no curvature across g, and the one-iteration SQP chatters about the goal at the force limits.
    bare = _final_states(PointMass())
    assert np.max(np.abs(bare[:, 0])) < 0.4 and np.max(np.abs(bare[:, 0])) > 0.05
    np.testing.assert_allclose(_final_states(PointMassResiduals()), 0.0, atol=1e-3)
