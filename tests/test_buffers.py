"""The symmetric n-step replay buffer, on tiny hand-filled buffers (in the style of SB3's test_n_step_replay.py)."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import NStepReplayBuffer

from sb3_dvmpc.buffers import SymmetricNStepReplayBuffer, resolve_callable

OBS_DIM = 4


def mirror_obs(obs: np.ndarray) -> np.ndarray:
    """A non-trivial involution: negate entries 1 and 3 (as the UGV map negates the lateral entries)."""
    out = np.array(obs, copy=True)
    out[..., [1, 3]] *= -1
    return out


def mirror_action(action: np.ndarray) -> np.ndarray:
    out = np.array(action, copy=True)
    out[..., 1] *= -1
    return out


def create_buffer(n_steps: int = 3, gamma: float = 0.9, n_envs: int = 1, buffer_size: int = 20, **kwargs):
    obs_space = gym.spaces.Box(low=-100, high=100, shape=(OBS_DIM,), dtype=np.float32)
    act_space = gym.spaces.Box(low=-1, high=1, shape=(2,), dtype=np.float32)
    return SymmetricNStepReplayBuffer(
        buffer_size, obs_space, act_space, device="cpu", n_envs=n_envs, n_steps=n_steps, gamma=gamma, **kwargs
    )


def fill_buffer(buffer, length: int, done_at: int | None = None, truncated_at: int | None = None) -> None:
    """obs = (i, i + 0.1 e, -i, 2 i + e) for env e; reward = -(i + 1); action = (0.01 i, 0.02 i + e)."""
    n_envs = buffer.n_envs
    for i in range(length):
        env_ids = np.arange(n_envs)
        obs = np.stack([np.full(n_envs, i), i + 0.1 * env_ids, np.full(n_envs, -i), 2 * i + env_ids], axis=1)
        next_obs = obs + np.array([1.0, 1.0, -1.0, 2.0])
        action = np.stack([np.full(n_envs, 0.01 * i), 0.02 * i + 0.1 * env_ids], axis=1)
        reward = np.full(n_envs, -(i + 1.0))
        done = np.full(n_envs, float(i == done_at))
        infos = [{"TimeLimit.truncated": i == truncated_at} for _ in range(n_envs)]
        buffer.add(obs.astype(np.float32), next_obs.astype(np.float32), action.astype(np.float32), reward, done, infos)


def test_every_augmented_sample_is_the_mirror_of_a_stored_one():
    buffer = create_buffer(n_envs=2, buffer_size=40, mirror_obs=mirror_obs, mirror_action=mirror_action)
    fill_buffer(buffer, length=10, done_at=4)
    batch = buffer.sample(16)
    assert batch.observations.shape == (32, OBS_DIM)
    obs, next_obs, actions = (t.numpy() for t in (batch.observations, batch.next_observations, batch.actions))
    stored_obs = buffer.observations[: buffer.pos].reshape(-1, OBS_DIM)
    stored_next = buffer.next_observations[: buffer.pos].reshape(-1, OBS_DIM)
    stored_act = buffer.actions[: buffer.pos].reshape(-1, 2)
    for i in range(16):
        # The first half are SB3's samples: stored rows.
        assert (stored_obs == obs[i]).all(axis=1).any()
        assert (stored_next == next_obs[i]).all(axis=1).any()
        assert (stored_act == actions[i]).all(axis=1).any()
        # The second half is their exact mirror, row for row.
        np.testing.assert_array_equal(obs[16 + i], mirror_obs(obs[i]))
        np.testing.assert_array_equal(next_obs[16 + i], mirror_obs(next_obs[i]))
        np.testing.assert_array_equal(actions[16 + i], mirror_action(actions[i]))
    for name in ("rewards", "dones", "discounts"):
        t = getattr(batch, name).numpy()
        np.testing.assert_array_equal(t[16:], t[:16], err_msg=name)
    # The mirror is not the identity on this data (entries 1 and 3 are nonzero somewhere).
    assert not np.array_equal(obs[16:], obs[:16])


@pytest.mark.parametrize("base_idx, done_at, truncated_at", [(0, None, None), (2, 3, None), (2, None, 3), (5, None, None)])
def test_n_step_return_matches_hand_computation(base_idx, done_at, truncated_at):
    gamma, n = 0.9, 3
    buffer = create_buffer(n_steps=n, gamma=gamma, mirror_obs=mirror_obs)
    fill_buffer(buffer, length=10, done_at=done_at, truncated_at=truncated_at)
    batch = buffer._get_samples(np.array([base_idx]))
    # rewards are -(i + 1); the sum stops after the first done/truncated step (inclusive).
    stop = min([s for s in (done_at, truncated_at) if s is not None and s >= base_idx] + [base_idx + n - 1])
    k = stop - base_idx + 1
    expected_return = sum(gamma**j * -(base_idx + j + 1.0) for j in range(k))
    np.testing.assert_allclose(batch.rewards.numpy().ravel(), [expected_return] * 2, rtol=1e-6)
    np.testing.assert_allclose(batch.discounts.numpy().ravel(), [gamma**k] * 2, rtol=1e-6)
    # Terminations mask the bootstrap; truncations do not.
    expected_done = float(done_at is not None and done_at == stop)
    np.testing.assert_array_equal(batch.dones.numpy().ravel(), [expected_done] * 2)
    # next_obs is the one at the end of the n-step segment: obs of index `stop` plus (1, 1, -1, 2).
    end = np.array([stop + 1, stop + 1, -(stop + 1), 2 * (stop + 1)], dtype=np.float32)
    np.testing.assert_array_equal(batch.next_observations.numpy()[0], end)
    np.testing.assert_array_equal(batch.next_observations.numpy()[1], mirror_obs(end))


def test_without_maps_equals_sb3_nstep_buffer():
    ours = create_buffer(n_envs=2)
    obs_space = gym.spaces.Box(low=-100, high=100, shape=(OBS_DIM,), dtype=np.float32)
    act_space = gym.spaces.Box(low=-1, high=1, shape=(2,), dtype=np.float32)
    ref = NStepReplayBuffer(20, obs_space, act_space, device="cpu", n_envs=2, n_steps=3, gamma=0.9)
    fill_buffer(ours, 8, done_at=5)
    fill_buffer(ref, 8, done_at=5)
    assert not ours.augmenting
    np.random.seed(3)
    a = ours.sample(7)
    np.random.seed(3)
    b = ref.sample(7)
    for x, y in zip(a, b, strict=True):
        th.testing.assert_close(x, y)


def test_maps_from_import_strings_and_pickle_round_trip():
    buffer = create_buffer(mirror_obs="numpy:negative", mirror_action="numpy:negative")
    fill_buffer(buffer, 6)
    batch = buffer._get_samples(np.array([1, 2]))
    th.testing.assert_close(batch.observations[2:], -batch.observations[:2])
    th.testing.assert_close(batch.actions[2:], -batch.actions[:2])
    clone = pickle.loads(pickle.dumps(buffer))
    np.testing.assert_array_equal(clone.observations, buffer.observations)
    th.testing.assert_close(clone._get_samples(np.array([1, 2])).rewards, batch.rewards)


def test_resolve_callable():
    assert resolve_callable(None) is None
    assert resolve_callable(np.abs) is np.abs
    assert resolve_callable("numpy:linalg.norm") is np.linalg.norm
    for bad in ("numpy.negative", "no_such_module_xyz:f", "numpy:no_such_function", "numpy:pi", 3):
        with pytest.raises(ValueError, match="mirror_obs"):
            resolve_callable(bad, "mirror_obs")


def test_bad_maps_raise_at_construction():
    with pytest.raises(ValueError, match="shape"):
        create_buffer(mirror_obs=lambda obs: obs[..., :2])
    with pytest.raises(ValueError, match="mirror_obs is None"):
        create_buffer(mirror_action=mirror_action)
