"""Bad input gets an error or a warning that names the value and what is allowed (issue 20, item 3)."""

from __future__ import annotations

import warnings

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.logger import configure
from test_sqp import DoubleIntegrator

from sb3_dvmpc import DVMPC
from sb3_dvmpc.mpc import check_prediction_model
from sb3_dvmpc.policies import parse_net_arch

UGV = "ugv_envs:UGV/PathTracking-v0"


def make_model(env: gym.Env | None = None, **kwargs) -> DVMPC:
    env = env if env is not None else gym.make(UGV, max_episode_steps=30)
    defaults = dict(learning_starts=10, batch_size=8, seed=0, n_steps=3, policy_kwargs={"net_arch": [8]})
    return DVMPC("MpcPolicy", env, **{**defaults, **kwargs})


# ------------------------------------------------------------------------------------------------- predict_value
def test_predict_value_tracks_no_gradient() -> None:
    model = make_model()
    obs = model.observation_space.sample()
    for target in (False, True):
        value = model.policy.predict_value(obs, target=target)
        assert value.requires_grad is False and value.grad_fn is None
        assert value.shape == ()


# ------------------------------------------------------------------------------------------------------ net_arch
@pytest.mark.parametrize(
    ("given", "widths"),
    [(64, (64,)), ([64, 64], (64, 64)), ((32,), (32,)), ([], ()), (np.int64(8), (8,)), ({"vf": [16, 8]}, (16, 8))],
)
def test_net_arch_forms(given, widths) -> None:
    assert parse_net_arch(given) == widths


@pytest.mark.parametrize("bad", ["64", "[64, 64]", [64, "64"], [0], [-8], 0, 2.5, True, [64.0], None])
def test_bad_net_arch_is_refused_by_value(bad) -> None:
    with pytest.raises(ValueError, match=r"net_arch=.*is invalid; allowed: an int \(one hidden layer\), a list or tuple"):
        parse_net_arch(bad)


@pytest.mark.parametrize("bad", [{"pi": [64], "vf": [64]}, {"pi": [64], "qf": [64]}, {"qf": [64]}])
def test_sb3_dicts_other_than_vf_say_the_policy_has_only_a_value_net(bad) -> None:
    with pytest.raises(ValueError, match=r"MpcPolicy has only a value net V\(s\).*the only dict key is 'vf'"):
        parse_net_arch(bad)


def test_net_arch_is_checked_at_construction() -> None:
    with pytest.raises(ValueError, match=r"net_arch='64' is invalid"):
        make_model(policy_kwargs={"net_arch": "64"})
    model = make_model(policy_kwargs={"net_arch": {"vf": [16]}})
    assert model.policy.net_arch == (16,) and model.policy.value_spec.net_arch == (16,)


# --------------------------------------------------------------------------------------- the prediction model
class NoObservationMap(DoubleIntegrator):
    """A model that lacks the required ``observation_function``."""

    observation_function = None


class ObservationRefTooShort(DoubleIntegrator):
    def observation_function(self, horizon):
        obs = ca.SX.sym("obs", 2)
        return ca.Function("split", [obs], [obs, ca.SX.zeros(1, horizon)])  # N columns, not N + 1


class ActionOfWrongInput(DoubleIntegrator):
    def action_function(self):
        x0, u0 = ca.SX.sym("x0", 2), ca.SX.sym("u0", 2)
        return ca.Function("action", [x0, u0], [u0[0]])


class WrongNx(DoubleIntegrator):
    nx = 3  # the dynamics have 2 states


class ValuePastNx(DoubleIntegrator):
    def value_input(self, x, ref):
        return x[2:4]  # reads past nx = 2


class WrongNValue(DoubleIntegrator):
    n_value = 3  # value_input gives 2


class WrongBounds(DoubleIntegrator):
    def bounds(self):
        return -np.ones(2), np.ones(2), -np.ones(2), np.ones(2)  # nu = 1


def double_integrator_env() -> gym.Env:
    from gymnasium.envs.classic_control import PendulumEnv

    env = PendulumEnv()
    env.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float32)
    env.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    return env


def test_a_missing_member_is_named_by_dvmpc() -> None:
    with pytest.raises(TypeError, match=r"NoObservationMap is not a PredictionModel: it lacks \['observation_function'\]"):
        DVMPC("MpcPolicy", double_integrator_env(), policy_kwargs={"prediction_model": NoObservationMap()})


def test_an_optional_member_is_named_by_the_mode_that_needs_it() -> None:
    from sb3_dvmpc.mpc import MpcSettings, MpcSolver

    class NoExpert(DoubleIntegrator):
        tracking_error = None
        dynamics = None

    with pytest.raises(TypeError, match=r"NoExpert lacks \['tracking_error'\], which mode='expert' needs"):
        MpcSolver(NoExpert(), MpcSettings(mode="expert", horizon=5))
    with pytest.raises(TypeError, match=r"NoExpert lacks \['dynamics'\], which mode='dmpc' with value_stage='lie'"):
        DVMPC("MpcPolicy", double_integrator_env(), policy_kwargs={"prediction_model": NoExpert(), "mode": "dmpc",
                                                                     "value_stage": "lie"})  # fmt: skip


@pytest.mark.parametrize(
    ("model", "message"),
    [
        (WrongNx(), r"WrongNx.discrete_dynamics\(\) is .*x of 2, u of 1, x_next of 2 entries.*nx=3, nu=1"),
        (ValuePastNx(), r"ValuePastNx.value_input\(x \(2,\), ref \(1,\)\) failed on CasADi symbols.*out of bounds"),
        (WrongNValue(), r"WrongNValue.value_input\(x, ref\) has 2 entries, but WrongNValue.n_value=3"),
        (WrongBounds(), r"WrongBounds.bounds\(\) gives u_lb of 2 entries; expected 1"),
        (ObservationRefTooShort(), r"observation_function\(1\) has inputs \[\(2, 1\)\] and outputs \[\(2, 1\), \(1, 1\)\]; "
                                   r"expected inputs \[any\] and outputs \[\(2, 1\), \(1, 2\)\]"),
        (ActionOfWrongInput(), r"ActionOfWrongInput.action_function\(\) has inputs \[\(2, 1\), \(2, 1\)\]"),
    ],
)
def test_inconsistent_sizes_are_named(model, message) -> None:
    with pytest.raises(ValueError, match=message):
        check_prediction_model(model)
    with pytest.raises(ValueError, match=message):
        DVMPC("MpcPolicy", double_integrator_env(), policy_kwargs={"prediction_model": model})


def test_the_robots_conform() -> None:
    from cartpole_envs.prediction import CartPolePredictionModel
    from ugv_envs.prediction import UGVPredictionModel

    for reward in ("dense", "sparse"):
        check_prediction_model(UGVPredictionModel(reward=reward))
        check_prediction_model(CartPolePredictionModel(reward=reward))
    check_prediction_model(DoubleIntegrator())


# ------------------------------------------------------------------------------------------- non-finite data
class Corrupt(gym.Wrapper):
    """Replaces the observation's entries ``obs_entries`` and/or the reward by ``value`` from step ``at`` of every
    episode on."""

    def __init__(self, env: gym.Env, at: int, value: float, obs_entries: tuple[int, ...] = (), reward: bool = False):
        super().__init__(env)
        self.at, self.value, self.obs_entries, self.corrupt_reward, self.k = at, value, obs_entries, reward, 0

    def reset(self, **kwargs):
        self.k = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.k += 1
        if self.k >= self.at:
            obs = obs.copy()
            obs[list(self.obs_entries)] = self.value
            reward = self.value if self.corrupt_reward else reward
        return obs, reward, terminated, truncated, info


@pytest.mark.parametrize(
    ("corruption", "message"),
    [
        (dict(at=15, reward=True, value=np.nan), r"produced 1 non-finite entry \(NaN or inf\) in its reward at env step 15"),
        (dict(at=15, obs_entries=(0, 3), value=np.inf), r"2 non-finite entries .* in its next observation at env step 15"),
        # The last step of an episode: the bad observation is the terminal one (the next is the reset's).
        (dict(at=30, obs_entries=(1,), value=np.nan), r"1 non-finite entry .* in its terminal observation at env step 30"),
    ],
)
def test_non_finite_env_data_is_named_when_stored(corruption, message) -> None:
    # Past learning_starts: the critic is training, and the bad step must be named before it reaches the loss.
    model = make_model(Corrupt(gym.make(UGV, max_episode_steps=30), **corruption))
    with pytest.raises(ValueError, match=message + r".*DVMPC stores what env.step\(\) returns"):
        model.learn(40)
    stored = corruption["at"] - 1
    assert model.replay_buffer.size() == stored and np.all(np.isfinite(model.replay_buffer.next_observations[:stored]))


def fill(model: DVMPC, n: int, obs_nan: int = 0, next_obs_nan: int = 0, reward: float = -0.1) -> None:
    rng = np.random.default_rng(0)
    dim = model.observation_space.shape[0]
    for _ in range(n):
        obs, next_obs = rng.uniform(-0.1, 0.1, size=(2, 1, dim)).astype(np.float32)
        obs[0, :obs_nan] = np.nan
        next_obs[0, :next_obs_nan] = np.nan
        model.replay_buffer.add(obs, next_obs, np.zeros((1, 2), np.float32), np.array([reward]), np.array([0.0]), [{}])


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (dict(obs_nan=2), r"holds 32 non-finite entries \(NaN or inf\) in its observations"),  # 2 entries x 16 rows
        (dict(next_obs_nan=1), r"holds \d+ non-finite entries \(NaN or inf\) in its next observations"),
        (dict(reward=np.inf), r"holds 16 non-finite entries \(NaN or inf\) in its rewards \(of 16\)"),
    ],
)
def test_a_non_finite_batch_is_blamed_on_the_data_not_the_learning_rate(bad, message) -> None:
    model = make_model(mirror=False)
    model._logger = configure(None, [])
    fill(model, 20, **bad)
    with pytest.raises(ValueError, match=message + r".*the env produced them.*not the learning rate, beta or gamma"):
        model.train(gradient_steps=1, batch_size=16)


def test_a_diverging_loss_on_finite_data_still_blames_the_settings() -> None:
    model = make_model(mirror=False)
    model._logger = configure(None, [])
    fill(model, 20, reward=-1e38)  # finite rewards whose squared errors overflow
    with pytest.raises(FloatingPointError, match="learning_rate"):
        model.train(gradient_steps=1, batch_size=16)


# ---------------------------------------------------------------------------------------------- positive rewards
def test_a_positive_reward_under_the_nonpositive_value_warns_once() -> None:
    model = make_model(Corrupt(gym.make(UGV, max_episode_steps=30), at=5, value=0.5, reward=True))
    with pytest.warns(UserWarning, match=r"DVMPC stored the reward 0.5 > 0.*'nonpositive'.*'value_output': 'linear'") as rec:
        model.learn(20)
    assert sum("reward 0.5 > 0" in str(w.message) for w in rec) == 1
    # The linear output allows positive values: no warning.
    linear = make_model(Corrupt(gym.make(UGV, max_episode_steps=30), at=5, value=0.5, reward=True),
                        policy_kwargs={"net_arch": [8], "value_output": "linear"})  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        linear.learn(20)


# ----------------------------------------------------------------------------------- observations out of bounds
def test_an_observation_outside_the_space_warns_once_and_is_counted() -> None:
    model = make_model()
    obs, _ = gym.make(UGV).reset(seed=0)
    high = model.observation_space.high
    far = obs.copy()
    far[[0, 2]] = 10 * high[[0, 2]]
    bounds = rf"entry 0: {10 * high[0]:.6g} not in \[{-high[0]:.6g}, {high[0]:.6g}\]; entry 2: "
    with pytest.warns(UserWarning, match=rf"outside its observation space \({bounds}.*qp_inaccurate.*once per policy"):
        model.predict(far)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model.predict(np.stack([far, obs, far]))  # counted, not warned again
        model.predict(obs)
    assert model.policy.n_out_of_bounds == 3


def test_out_of_bounds_observations_are_logged(tmp_path) -> None:
    import csv

    env = Corrupt(gym.make(UGV, max_episode_steps=10), at=3, value=50.0, obs_entries=(1,))
    model = make_model(env)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    with pytest.warns(UserWarning, match="entry 1: 50 not in"):
        model.learn(20, log_interval=1)
    rows = list(csv.DictReader((tmp_path / "progress.csv").open()))
    # Steps 3..9 of each 10-step episode are planned from out of bounds (the 10th is terminal, never planned from).
    assert [int(float(r["mpc/obs_out_of_bounds"])) for r in rows] == [7, 14]


# ------------------------------------------------------------------------------------ load with another task's env
@pytest.fixture(scope="module")
def saved_dense(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """A dense-reward model of each robot, trained a few steps and saved."""
    paths = {}
    for robot, dense in (("ugv", UGV), ("cartpole", "cartpole_envs:CartPole/SwingUp-v0")):
        model = make_model(gym.make(dense, max_episode_steps=20), policy_kwargs={"net_arch": [8], "horizon": 5})
        model.learn(12)
        paths[robot] = tmp_path_factory.mktemp(robot) / "dense.zip"
        model.save(paths[robot])
    return paths


@pytest.mark.parametrize(
    ("robot", "sparse"), [("ugv", "UGV/PathTrackingSparse-v0"), ("cartpole", "CartPole/SwingUpSparse-v0")]
)
def test_load_with_the_sparse_env_refuses_the_saved_dense_model(saved_dense, robot, sparse) -> None:
    env = gym.make(f"{robot}_envs:{sparse}", max_episode_steps=20)
    message = (
        rf"the env \({sparse}\) has another prediction model than the saved one \(they differ in reward_type: 'dense' vs "
        r"'sparse'\)\. Saved: .*reward='dense'.*The env's: .*reward='sparse'.*prediction_model='saved'.*prediction_model='env'"
    )
    with pytest.raises(ValueError, match=message):
        DVMPC.load(saved_dense[robot], env=env)
    # Explicitly kept: the saved model plans, as trained.
    kept = DVMPC.load(saved_dense[robot], env=env, prediction_model="saved")
    assert kept.policy.prediction_model.reward_type == "dense" and kept.policy.mode == "tdmpc"
    # Explicitly replaced: the env's model plans, in DMPC (its reward cannot be a cost), with the trained critic.
    with pytest.warns(UserWarning, match=r"saved mode 'tdmpc' .* plans in mode 'dmpc' with reward_weight=0") as rec:
        switched = DVMPC.load(saved_dense[robot], env=env, prediction_model="env")
    assert rec[0].filename == __file__  # the warning points at the load call
    assert switched.policy.prediction_model == env.unwrapped.prediction_model() and switched.policy.mode == "dmpc"
    for a, b in zip(switched.policy.value_net.parameters(), kept.policy.value_net.parameters(), strict=True):
        assert bool((a == b).all())
    switched.learn(5)
    assert switched.policy.prediction_model.reward_type == "sparse"


def test_load_with_the_training_task_or_another_tau_passes(saved_dense) -> None:
    # The turning lag is the plant's, not the nominal model's: a mismatch experiment loads without a choice.
    for env in (gym.make(UGV), gym.make(UGV, turn_time_constant=0.8, path="curves")):
        with warnings.catch_warnings():
            warnings.simplefilter("error", UserWarning)
            loaded = DVMPC.load(saved_dense["ugv"], env=env)
        assert loaded.policy.prediction_model.reward_type == "dense"
    with pytest.raises(ValueError, match=r"prediction_model='both'; allowed: \('check', 'saved', 'env'\)"):
        DVMPC.load(saved_dense["ugv"], env=gym.make(UGV), prediction_model="both")
