"""The UGV path-tracking env: API checks, determinism, bounds, rewards, geometry, episode end, pickling."""

from __future__ import annotations

import importlib.util
import pickle
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import ugv_envs
from ugv_envs.frenet import CMD_SLICE, PREVIEW_START, preview_view
from ugv_envs.paths import PATH_NAMES
from ugv_envs.tracking_env import UGVPathTrackingEnv

IDS = list(ugv_envs.ENV_IDS)
L = 0.2  # control-point offset of the default UnicycleParams


def control_point_tracker(obs: np.ndarray, y_target: float = 0.0, gain: float = 1.0) -> np.ndarray:
    """Feedback-linearising control-point tracker (test helper): P's desired velocity in the reference frame is
    (v_ref - gain x_e, -gain (y_e - y_target)), rotated into the body frame. Returns the normalised action."""
    x_e, y_e, psi_e = (float(v) for v in obs[:3])
    vx, vy = 0.5 - gain * x_e, -gain * (y_e - y_target)
    c, s = np.cos(psi_e), np.sin(psi_e)
    v, omega = c * vx + s * vy, (-s * vx + c * vy) / L
    v, omega = np.clip(v, -0.5, 1.0), np.clip(omega, -1.5, 1.5)
    return np.array([(v - 0.25) / 0.75, omega / 1.5], dtype=np.float32)


# ---------------------------------------------------------------------------- API checkers
@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("path", PATH_NAMES)
def test_checkers_pass_without_warnings(env_id: str, path: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(f"ugv_envs:{env_id}", path=path)
        gym_check_env(env.unwrapped)
        sb3_check_env(UGVPathTrackingEnv(path=path, reward=ugv_envs.ENV_IDS[env_id]), warn=True)
        env.close()


def test_ids_differ_in_the_reward_default() -> None:
    assert gym.make("ugv_envs:UGV/PathTracking-v0").unwrapped.reward_type == "dense"
    assert gym.make("ugv_envs:UGV/PathTrackingSparse-v0").unwrapped.reward_type == "sparse"
    assert gym.make("UGV/PathTrackingSparse-v0", reward="dense").unwrapped.reward_type == "dense"


def test_exposed_attributes() -> None:
    env = UGVPathTrackingEnv(path="curves", turn_time_constant=0.3, preview_steps=7, dt=0.05)
    assert env.params.dt == 0.05 and env.tau == 0.3 and env.preview_steps == 7 and env.reward_type == "dense"
    assert env.reference is not None and env.reference.name == "curves"
    assert env.observation_space.shape == (PREVIEW_START + 21,) and env.n_steps == 500


# ---------------------------------------------------------------------------- determinism and bounds
@pytest.mark.parametrize("path", ["random", "figure_eight"])
def test_same_seed_same_actions_same_trajectory(path: str) -> None:
    def rollout() -> list[np.ndarray]:
        env = UGVPathTrackingEnv(path=path, start="spread")
        obs, _ = env.reset(seed=42)
        rng = np.random.default_rng(7)
        out = [obs]
        for _ in range(60):
            obs, r, term, trunc, _ = env.step(rng.uniform(-1, 1, 2))
            out.append(np.append(obs, r))
            if term or trunc:
                break
        return out

    a, b = rollout(), rollout()
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    env = UGVPathTrackingEnv()
    first, _ = env.reset(seed=1)
    other, _ = env.reset(seed=2)
    assert not np.array_equal(first, other)


@pytest.mark.parametrize(("path", "tau"), [(p, 0.6) for p in PATH_NAMES] + [("random", 0.0), ("tight_turn", 0.01)])
def test_observations_stay_inside_the_space(path: str, tau: float) -> None:
    env = UGVPathTrackingEnv(path=path, turn_time_constant=tau, start="spread", init_heading=np.pi, init_v=(-0.5, 1.0),
                             init_omega=1.5, preview_steps=10)  # fmt: skip
    rng = np.random.default_rng(0)
    space = env.observation_space
    for episode in range(3):
        obs, _ = env.reset(seed=episode)
        assert space.contains(obs)
        for _ in range(80):
            # Bang-bang actions push velocities and errors to their limits.
            action = rng.choice([-1.0, 1.0], 2) if episode % 2 else rng.uniform(-1.2, 1.2, 2)
            obs, _, term, trunc, _ = env.step(action)
            assert space.contains(obs), (obs[~((obs >= space.low) & (obs <= space.high))],)
            if term or trunc:
                break


# ---------------------------------------------------------------------------- geometry and rewards
def test_error_coordinates_against_hand_geometry() -> None:
    env = UGVPathTrackingEnv(path="straight")
    obs, info = env.reset(seed=0, options={"start_error": [0.0, 0.0, 0.0, 0.0, 0.0]})
    np.testing.assert_allclose(obs[:7], 0.0, atol=1e-7)
    np.testing.assert_allclose(info["pose"], [-L, 0.0, 0.0], atol=1e-12)  # the axle is l behind P
    # The default ("fixed") start on the straight path: P 0.5 m to the left, at rest, heading along.
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(obs[:7], [0.0, 0.5, 0, 0, 0, 0, 0], atol=1e-7)
    np.testing.assert_allclose(info["pose"], [-L, 0.5, 0.0], atol=1e-12)
    # Preview on the straight: the reference moves 0.05 m per step along x.
    np.testing.assert_allclose(preview_view(obs), np.column_stack([0.05 * np.arange(1, 21), np.zeros(20), np.zeros(20)]),
                               atol=1e-6)  # fmt: skip
    # A robot whose axle sits on the reference pose, turned by +90 deg: P is l to the left, x_e = 0.
    env.reset(seed=0)
    env._z = np.array([0.0, 0.0, np.pi / 2, 0.0, 0.0])
    obs = env._observe()[0]
    np.testing.assert_allclose(obs[:3], [0.0, L, np.pi / 2], atol=1e-7)
    # Heading along, axle on the reference: P is l ahead.
    env._z = np.array([0.0, 0.3, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(env._observe()[0][:3], [L, 0.3, 0.0], atol=1e-7)


def test_preview_on_an_arc_matches_circle_geometry() -> None:
    env = UGVPathTrackingEnv(path="tight_turn", preview_steps=5)
    env.reset(seed=0)
    # 5 m straight + 0.3 m ramp: at 5.6 m (t = 11.2 s) the reference is inside the constant-radius hold.
    env._k = 112
    ref = env.reference.pose(11.2)
    env._z = np.concatenate([ref - [L * np.cos(ref[2]), L * np.sin(ref[2]), 0.0], [0.5, 0.0]])  # P on the reference
    obs = env._observe()[0]
    np.testing.assert_allclose(obs[:3], 0.0, atol=1e-6)
    radius = 0.6
    theta = 0.05 * np.arange(1, 6) / radius
    expected = np.column_stack([radius * np.sin(theta), radius * (1 - np.cos(theta)), theta])
    np.testing.assert_allclose(preview_view(obs), expected, atol=2e-5)


@pytest.mark.parametrize(
    ("start", "dense", "sparse"),
    [
        ([0.0, 0.3, 0.0, 0.5, 0.0], -0.09, -0.5),  # 0.3 m left, moving with the reference
        ([0.05, -0.05, 0.0, 0.5, 0.0], -0.005, 0.0),  # inside the 0.1 m box
        ([-0.2, 0.0, 0.0, 0.5, 0.0], -0.04, -0.5),  # behind, |x_e| > 0.1 alone
        ([0.0, 0.0, 0.0, 0.5, 0.0], 0.0, 0.0),
    ],
)
def test_rewards_at_chosen_states(start: list[float], dense: float, sparse: float) -> None:
    # Moving at v_ref along the straight with no turn keeps the error constant over the step.
    keep = np.array([(0.5 - 0.25) / 0.75, 0.0])
    for reward, expected in (("dense", dense), ("sparse", sparse)):
        env = UGVPathTrackingEnv(path="straight", reward=reward, turn_time_constant=0.0)
        env.reset(seed=0, options={"start_error": start})
        obs, r, term, trunc, info = env.step(keep)
        np.testing.assert_allclose(obs[:2], start[:2], atol=1e-6)
        assert r == pytest.approx(expected, abs=1e-9) and not term and not trunc
        assert info["tracking_error"] == pytest.approx(np.hypot(*start[:2]), abs=1e-9)
        assert info["progress"] == pytest.approx(0.05 + start[0], abs=1e-9)
        assert info["reference_progress"] == pytest.approx(0.05)
        np.testing.assert_allclose(info["reference_pose"], [0.05, 0.0, 0.0], atol=1e-12)


def test_last_command_in_observation_and_clipping() -> None:
    env = UGVPathTrackingEnv(path="curves")
    env.reset(seed=0)
    obs, *_ = env.step(np.array([5.0, -3.0]))
    np.testing.assert_allclose(obs[CMD_SLICE], [1.0, -1.5])  # clipped to [-1, 1], then v_max, -omega_max
    other = UGVPathTrackingEnv(path="curves")
    other.reset(seed=0)
    np.testing.assert_array_equal(other.step(np.array([1.0, -1.0]))[0], obs)
    for bad in (np.array([np.nan, 0.0]), [0.0, np.inf]):
        with pytest.raises(ValueError, match="not finite"):
            env.step(bad)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


# ---------------------------------------------------------------------------- episode end
@pytest.mark.parametrize("reward", ["dense", "sparse"])
def test_termination_never_pays_better_than_staying(reward: str) -> None:
    kwargs = dict(path="straight", reward=reward, episode_duration=6.0, max_track_error=1.5)
    start = {"start_error": [0.0, 1.3, 0.0, 0.5, 0.0]}
    # Leave the track: full speed, full turn away from the path.
    env = UGVPathTrackingEnv(**kwargs)
    env.reset(seed=0, options=start)
    leave_return, k = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(np.array([1.0, 1.0]))
        leave_return += r
        k += 1
        if term or trunc:
            break
    assert term and not trunc and k < env.n_steps
    worst = -(1.5**2) if reward == "dense" else -0.5
    step_reward = -(info["x_e"] ** 2 + info["y_e"] ** 2) if reward == "dense" else -0.5
    assert r == pytest.approx(step_reward + worst * (env.n_steps - k))
    assert info["termination_penalty"] == pytest.approx(worst * (env.n_steps - k))
    # The terminal reward is no better than the worst on-track reward for it and every remaining step.
    assert r <= worst * (env.n_steps - k + 1)
    # Stay on the track for the whole episode, as badly as possible: hug the edge at 1.45 m.
    env = UGVPathTrackingEnv(**kwargs)
    obs, _ = env.reset(seed=0, options=start)
    stay_return = 0.0
    errors = []
    for _ in range(env.n_steps):
        obs, r, term, trunc, info = env.step(control_point_tracker(obs, y_target=1.45))
        stay_return += r
        errors.append(info["tracking_error"])
        assert not term
    assert trunc and max(errors) > 1.4
    assert leave_return <= stay_return


@pytest.mark.parametrize("path", ["straight", "curves", "tight_turn", "figure_eight"])
def test_named_paths_truncate_at_their_end_while_tracking(path: str) -> None:
    env = UGVPathTrackingEnv(path=path, turn_time_constant=0.0)
    obs, info = env.reset(seed=0)
    n = 0
    while True:
        obs, r, term, trunc, info = env.step(control_point_tracker(obs, gain=2.0))
        n += 1
        if term or trunc:
            break
    assert trunc and not term and n == env.n_steps == int(round(env.reference.duration / 0.1 - 1e-6))
    assert info["tracking_error"] < 0.05
    # Tracking well, the projected progress is the reference's progress.
    assert info["progress"] == pytest.approx(info["reference_progress"], abs=0.05)
    assert info["reference_progress"] == pytest.approx(0.5 * n * 0.1)


def test_random_episode_length_and_new_path_each_episode() -> None:
    env = UGVPathTrackingEnv(episode_duration=3.0)
    env.reset(seed=0)
    first = env.reference
    assert env.n_steps == 30 and first.duration == 3.0
    env.reset()
    assert env.reference is not first and not np.allclose(env.reference.kappa[:100], first.kappa[:100])


# ---------------------------------------------------------------------------- pickling, rendering, misc
def test_pickle_round_trip_mid_episode() -> None:
    for env in (UGVPathTrackingEnv(render_mode="rgb_array"), gym.make("ugv_envs:UGV/PathTrackingSparse-v0", path="curves")):
        env.reset(seed=3)
        for _ in range(5):
            env.step(np.array([0.4, 0.2]))
        if env.render_mode == "rgb_array":
            env.render()  # the cached figure must not break pickling
        clone = pickle.loads(pickle.dumps(env))
        a = np.array([0.1, -0.7])
        o1, r1, te1, tr1, i1 = env.step(a)
        o2, r2, te2, tr2, i2 = clone.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, te1, tr1) == (r2, te2, tr2) and i1["progress"] == i2["progress"]
        # The random generator travels too: the next episodes agree.
        np.testing.assert_array_equal(env.reset()[0], clone.reset()[0])


def test_render_rgb_array() -> None:
    env = UGVPathTrackingEnv(path="figure_eight", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([0.5, 0.5]))
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    assert frame.std() > 0  # something is drawn
    env.close()
    env.close()
    assert UGVPathTrackingEnv().render() is None


def test_render_without_matplotlib_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    from gymnasium.error import DependencyNotInstalled

    for name in ("matplotlib", "matplotlib.backends.backend_agg", "matplotlib.figure"):
        monkeypatch.setitem(sys.modules, name, None)  # None in sys.modules makes the import fail
    env = UGVPathTrackingEnv(render_mode="rgb_array")
    env.reset(seed=0)
    with pytest.raises(DependencyNotInstalled, match=r"sb3-dvmpc\[plots\]"):
        env.render()


def test_fresh_objects_every_call() -> None:
    env = UGVPathTrackingEnv(path="curves")
    o1, i1 = env.reset(seed=0)
    o2, _, _, _, i2 = env.step(np.zeros(2))
    o3, _, _, _, i3 = env.step(np.zeros(2))
    assert o2 is not o3 and i2 is not i3 and i2["reference_pose"] is not i3["reference_pose"] and i2["pose"] is not i3["pose"]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"path": "circle"}, "allowed: random, straight, curves, tight_turn, figure_eight"),
        ({"reward": "shaped"}, "allowed: dense, sparse"),
        ({"start": "middle"}, "allowed: None, spread, fixed"),
        ({"render_mode": "human"}, "allowed: None, rgb_array"),
        ({"preview_steps": 0}, "preview_steps"),
        ({"dt": -0.1}, "dt"),
        ({"turn_time_constant": -1.0}, "turn_time_constant"),
        ({"turn_time_constant": 0.001}, "turn_time_constant"),
        ({"max_track_error": 0.1}, "max_track_error"),
        ({"max_track_error": 0.6}, "largest start error"),
        ({"init_v": (0.0, 2.0)}, "init_v"),
        ({"init_omega": 2.0}, "init_omega"),
        ({"init_along": (0.5, -0.5)}, "init_along"),
        ({"path": "curves", "episode_duration": 100.0}, "episode_duration"),
    ],
)
def test_bad_arguments_raise(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        UGVPathTrackingEnv(**kwargs)


def test_bad_reset_options_raise() -> None:
    env = UGVPathTrackingEnv()
    with pytest.raises(ValueError, match="allowed: start_error"):
        env.reset(options={"start_state": [0, 0, 0, 0, 0]})
    with pytest.raises(ValueError, match="off the track"):
        env.reset(options={"start_error": [2.0, 0, 0, 0, 0]})
    with pytest.raises(ValueError, match="velocities"):
        env.reset(options={"start_error": [0, 0, 0, 3.0, 0]})


@pytest.mark.skipif(importlib.util.find_spec("ugv_envs.prediction") is None, reason="ugv_envs.prediction not written yet")
def test_prediction_model() -> None:
    env = UGVPathTrackingEnv(path="curves", preview_steps=12, reward="sparse")
    model = env.prediction_model()
    assert model.max_horizon == 12 and model.dt == env.params.dt and not model.reward_is_differentiable
    pickle.loads(pickle.dumps(model))
