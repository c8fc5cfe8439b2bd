"""The mirror property: a mirrored start on the mirrored path, driven by mirrored actions, gives the mirrored
observations and equal rewards. The maps are tested through the env, not against their own formula."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ugv_envs.paths import make_path
from ugv_envs.symmetry import mirror_action, mirror_error_state, mirror_obs
from ugv_envs.tracking_env import UGVPathTrackingEnv


def _run_pair(path, start, reward: str, tau: float, seed: int, n: int = 60) -> int:
    env = UGVPathTrackingEnv(path=path, reward=reward, turn_time_constant=tau)
    mirror = UGVPathTrackingEnv(path=path.mirrored(), reward=reward, turn_time_constant=tau)
    obs, _ = env.reset(seed=seed, options={"start_error": start})
    obs_m, _ = mirror.reset(seed=seed, options={"start_error": mirror_error_state(start)})
    np.testing.assert_allclose(obs_m, mirror_obs(obs), atol=1e-6)
    rng = np.random.default_rng(seed)
    steps = 0
    for _ in range(n):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        obs, r, term, trunc, info = env.step(action)
        obs_m, r_m, term_m, trunc_m, info_m = mirror.step(mirror_action(action))
        steps += 1
        np.testing.assert_allclose(obs_m, mirror_obs(obs), atol=1e-5)
        assert r_m == pytest.approx(r, rel=1e-9, abs=1e-12)
        assert (term_m, trunc_m) == (term, trunc)
        assert info_m["progress"] == pytest.approx(info["progress"], abs=1e-9)
        if term or trunc:
            break
    return steps


@pytest.mark.parametrize("name", ["curves", "tight_turn", "figure_eight", "random"])
@pytest.mark.parametrize("reward", ["dense", "sparse"])
def test_mirror_property_on_curved_paths(name: str, reward: str) -> None:
    path = make_path(name, rng=np.random.default_rng(5), tail=3.0)
    start = [0.3, -0.25, 0.4, 0.6, -0.3]  # ahead, to the right, turned left, moving
    assert _run_pair(path, start, reward, tau=0.6, seed=1) > 10


def test_mirror_property_on_the_straight_path_with_its_side_start() -> None:
    # The straight path is its own mirror image, but its fixed start (0.5 m left) is not: the map must still hold.
    env = UGVPathTrackingEnv(path="straight")
    obs, _ = env.reset(seed=0)
    assert obs[1] == pytest.approx(0.5)
    assert mirror_obs(obs)[1] == pytest.approx(-0.5)
    path = make_path("straight", tail=3.0)
    for tau in (0.0, 0.6):
        assert _run_pair(path, obs[:5], "dense", tau=tau, seed=2) > 10


def test_maps_on_batches_and_tensors() -> None:
    env = UGVPathTrackingEnv(path="curves")
    obs = np.stack([env.reset(seed=0)[0], env.step(np.array([0.3, 0.8]))[0], env.step(np.array([0.1, -0.5]))[0]])
    batch = mirror_obs(obs)
    assert batch.shape == obs.shape and batch.dtype == np.float32
    for row, mirrored in zip(obs, batch, strict=True):
        np.testing.assert_array_equal(mirror_obs(row), mirrored)
    np.testing.assert_array_equal(mirror_obs(batch), obs)  # an involution
    tensor = torch.as_tensor(obs)
    np.testing.assert_array_equal(mirror_obs(tensor).numpy(), batch)
    actions = np.array([[0.2, 0.7], [-1.0, -0.3]], dtype=np.float32)
    np.testing.assert_array_equal(mirror_action(actions), np.array([[0.2, -0.7], [-1.0, 0.3]], dtype=np.float32))
    np.testing.assert_array_equal(mirror_action(torch.as_tensor(actions)).numpy(), mirror_action(actions))
    with pytest.raises(ValueError, match="7 \\+ 3"):
        mirror_obs(np.zeros(8))
    with pytest.raises(ValueError, match="last dimension of 2"):
        mirror_action(np.zeros(3))
