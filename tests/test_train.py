"""DVMPC's critic update: n-step targets, the loss terms, the Polyak target and the weights that reach the MPC."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_dvmpc import DVMPC, SymmetricNStepReplayBuffer
from sb3_dvmpc.mpc.value import flat_parameters, load_flat_parameters

ENV_ID = "ugv_envs:UGV/PathTracking-v0"


def make_model(**kwargs) -> DVMPC:
    env = gym.make(ENV_ID, max_episode_steps=30)
    defaults = dict(learning_starts=10, batch_size=16, seed=0, n_steps=3, gamma=0.9)
    return DVMPC("MpcPolicy", env, **{**defaults, **kwargs})


def fill_by_hand(model: DVMPC, length: int, done_at: int | None = None) -> np.ndarray:
    """Store ``length`` transitions with random observations; reward of step i is -(i + 1) / 10."""
    rng = np.random.default_rng(0)
    space = model.observation_space
    obs_seq = rng.uniform(-0.5, 0.5, size=(length + 1, space.shape[0])).astype(np.float32)
    for i in range(length):
        model.replay_buffer.add(
            obs_seq[i : i + 1],
            obs_seq[i + 1 : i + 2],
            np.zeros((1, 2), dtype=np.float32),
            np.array([-(i + 1) / 10]),
            np.array([float(i == done_at)]),
            [{"TimeLimit.truncated": False}],
        )
    return obs_seq


@pytest.mark.parametrize("done_at", [None, 5])
def test_n_step_target_equals_hand_computation(done_at):
    model = make_model()
    obs_seq = fill_by_hand(model, 10, done_at=done_at)
    # Make the target net differ from the online net, so that using the wrong one would show.
    with th.no_grad():
        for p in model.policy.value_target.parameters():
            p.add_(0.1)
    gamma, n = 0.9, 3
    for i in (0, 3, 4, 6):
        data = model.replay_buffer._get_samples(np.array([i]))
        stop = min(i + n - 1, done_at if done_at is not None and done_at >= i else 10**9)
        k = stop - i + 1
        expected = sum(gamma**j * -(i + j + 1) / 10 for j in range(k))
        if stop != done_at:
            s_k = model.policy.value_input(th.as_tensor(obs_seq[i + k]))
            expected += gamma**k * model.policy.value_target(s_k).item()
        got = model.n_step_target(data).numpy()
        # Both halves (stored and mirrored) have the same target when the value is mirror-symmetric; here the net
        # is not, so only the first row is compared with the hand value.
        np.testing.assert_allclose(got[0], expected, rtol=1e-5, atol=1e-6)


def test_gradient_penalty_equals_finite_differences():
    model = make_model(beta=0.5)
    fill_by_hand(model, 12)
    data = model.replay_buffer._get_samples(np.arange(6))
    parts = model.critic_loss(data)
    net = model.policy.value_net.double()
    s = model.policy.value_input(data.observations).double()
    eps = 1e-6
    grads = th.zeros_like(s)
    with th.no_grad():
        for j in range(s.shape[1]):
            d = th.zeros_like(s)
            d[:, j] = eps
            grads[:, j] = (net(s + d) - net(s - d)) / (2 * eps)
    expected = th.mean(th.sum(grads**2, dim=-1)).item()
    np.testing.assert_allclose(parts["grad_penalty"].item(), expected, rtol=1e-4)
    assert parts["grad_penalty"].item() > 0


def test_loss_is_mse_plus_weighted_penalties():
    model = make_model(beta=0.3, weight_decay=0.01)
    fill_by_hand(model, 12)
    data = model.replay_buffer._get_samples(np.arange(8))
    parts = model.critic_loss(data)
    v = model.policy.value_net(model.policy.value_input(data.observations))
    mse = th.mean((model.n_step_target(data) - v) ** 2)
    # The squared norm of the weights the forward pass uses (the input-convex net's nonnegative W, not their free
    # parameters), i.e. of the MPC's parameter vector.
    l2 = float(np.sum(model.policy.value_net.mpc_parameters() ** 2))
    np.testing.assert_allclose(parts["mse"].item(), mse.item(), rtol=1e-6)
    np.testing.assert_allclose(parts["l2"].item(), l2, rtol=1e-5)
    np.testing.assert_allclose(parts["loss"].item(), mse.item() + 0.3 * parts["grad_penalty"].item() + 0.01 * l2, rtol=1e-5)


def test_off_data_prior_on_a_degenerate_batch_equals_hand_value():
    # Every stored observation is the same (and not mirrored): the batch's box has zero width, so every off-data point
    # is that input and the prior is mean((V(s) - min R_n)^2), computable by hand.
    model = make_model(beta=0.0, weight_decay=0.0, value_prior_weight=0.7, value_prior_margin=0.5, mirror=False)
    obs = np.full((1, model.observation_space.shape[0]), 0.2, dtype=np.float32)
    for i in range(8):
        model.replay_buffer.add(obs, obs, np.zeros((1, 2), np.float32), np.array([-(i + 1) / 10]), np.array([0.0]),
                                [{"TimeLimit.truncated": False}])  # fmt: skip
    data = model.replay_buffer._get_samples(np.arange(6))
    parts = model.critic_loss(data)
    target = model.n_step_target(data)
    v = model.policy.value_net(model.policy.value_input(data.observations))
    expected_prior = th.mean((v - target.min()) ** 2).item()
    np.testing.assert_allclose(parts["prior"].item(), expected_prior, rtol=1e-6)
    np.testing.assert_allclose(parts["loss"].item(), parts["mse"].item() + 0.7 * expected_prior, rtol=1e-6)
    assert expected_prior > 0


def test_off_data_points_fill_the_widened_box_and_the_prior_is_off_by_default():
    model = make_model(value_prior_margin=0.25)
    s = th.tensor([[0.0, -1.0], [2.0, 1.0], [1.0, 0.0]])
    th.manual_seed(0)
    pts = th.cat([model.off_data_inputs(s) for _ in range(400)])  # (1200, 2)
    lo, hi = th.tensor([-0.5, -1.5]), th.tensor([2.5, 1.5])  # the box [0, 2] x [-1, 1] widened by a quarter of each side
    assert th.all(pts >= lo) and th.all(pts <= hi)
    # Uniform: the points reach well beyond the data's own range on both sides of every dimension.
    assert th.all(pts.min(dim=0).values < lo + 0.05) and th.all(pts.max(dim=0).values > hi - 0.05)
    fill_by_hand(model, 12)
    assert model.critic_loss(model.replay_buffer._get_samples(np.arange(4)))["prior"].item() == 0.0


@pytest.mark.parametrize("bad", [{"value_prior_weight": -0.1}, {"value_prior_margin": -1.0}])
def test_bad_prior_arguments_raise(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        make_model(**bad)


def test_train_polyak_and_mpc_parameters_equal_torch_weights():
    tau = 0.2
    model = make_model(tau=tau, gate_every=0)  # ungated: the MPC takes the update at once
    fill_by_hand(model, 12)
    model._setup_learn(100)  # sets up the logger as learn() would
    target_before = flat_parameters(model.policy.value_target)
    theta_before = flat_parameters(model.policy.value_net)
    model.train(gradient_steps=1, batch_size=8)
    theta = flat_parameters(model.policy.value_net)
    assert not np.allclose(theta, theta_before)
    np.testing.assert_allclose(
        flat_parameters(model.policy.value_target), (1 - tau) * target_before + tau * theta, rtol=1e-5, atol=1e-7
    )
    mpc_theta = model.policy.value_net.mpc_parameters()
    np.testing.assert_array_equal(np.asarray(model.policy.solver.value_parameters, dtype=np.float64).ravel(), mpc_theta)
    assert model._n_updates == 1


def test_non_finite_weights_never_reach_the_mpc():
    model = make_model()
    fill_by_hand(model, 12)
    model._setup_learn(100)
    good = np.asarray(model.policy.solver.value_parameters, dtype=np.float64).copy()
    theta = flat_parameters(model.policy.value_net)
    theta[3] = np.nan
    load_flat_parameters(model.policy.value_net, theta)
    with pytest.raises(FloatingPointError, match="learning_rate"):
        model.train(gradient_steps=1, batch_size=8)
    np.testing.assert_array_equal(np.asarray(model.policy.solver.value_parameters, dtype=np.float64).ravel(), good)


def test_default_buffer_is_symmetric_n_step_with_the_models_maps():
    model = make_model(n_steps=4, gamma=0.95)
    buffer = model.replay_buffer
    assert isinstance(buffer, SymmetricNStepReplayBuffer)
    assert (buffer.n_steps, buffer.gamma) == (4, 0.95)
    if hasattr(model.policy.prediction_model, "mirror_obs"):
        assert buffer.augmenting
    assert not make_model(mirror=False).replay_buffer.augmenting
