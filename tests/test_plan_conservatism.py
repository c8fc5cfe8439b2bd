"""Conservatism at the planner's states (DVMPC's ``plan_conservatism``): the plan buffer, the planned value inputs and
the loss term."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_dvmpc import DVMPC
from sb3_dvmpc.buffers import PlanStateBuffer

CARTPOLE = "cartpole_envs:CartPole/SwingUp-v0"


def test_plan_buffer_is_a_ring_that_drops_non_finite_rows() -> None:
    buf = PlanStateBuffer(3, 2)
    buf.add(np.array([[1.0, 1.0], [np.nan, 0.0], [2.0, 2.0]]))
    assert len(buf) == 2 and not buf.full
    buf.add(np.array([[3.0, 3.0], [4.0, 4.0]]))  # the oldest row (1, 1) is overwritten
    assert len(buf) == 3 and buf.full
    np.testing.assert_array_equal(np.sort(buf.rows[:, 0]), [2.0, 3.0, 4.0])
    draws = buf.sample(200, np.random.default_rng(0))
    assert draws.shape == (200, 2) and set(draws[:, 0]) == {2.0, 3.0, 4.0}
    with pytest.raises(ValueError, match="empty"):
        PlanStateBuffer(2, 2).sample(1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="capacity=0"):
        PlanStateBuffer(0, 2)


@pytest.mark.parametrize(("mode", "stages"), [("tdmpc", (4,)), ("dmpc", (1, 2, 3, 4)), ("expert", ())])
def test_read_stages_follow_the_mode(mode: str, stages: tuple[int, ...]) -> None:
    model = DVMPC("MpcPolicy", gym.make(CARTPOLE), policy_kwargs={"mode": mode, "horizon": 4})
    assert model.policy.value_read_stages() == stages


def test_the_planned_first_state_is_where_the_matched_plant_goes() -> None:
    # The cart-pole's plant is its model (no lag): the plan's state 1, mapped to a value input, is the value input of
    # the next observation, which is what makes "the planner's states" comparable with the data's.
    env = gym.make(CARTPOLE)
    model = DVMPC("MpcPolicy", env, policy_kwargs={"mode": "dmpc", "horizon": 6}, seed=0)
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        action, _ = model.policy.predict(obs[None])
        (s_plan,) = model.policy.planned_value_inputs(obs[None])
        assert s_plan.shape == (6, model.policy.prediction_model.n_value)
        obs, *_ = env.step(action[0])
        # Up to the RTI plan's shooting gap (one SQP iteration leaves x_1 slightly off F(x_0, u_0)).
        np.testing.assert_allclose(s_plan[0], model.policy.value_input(obs), atol=2e-3)


def test_the_loss_term_is_alpha_times_the_return_spread_times_the_plan_gap() -> None:
    env = gym.make(CARTPOLE)
    kwargs = dict(learning_starts=0, batch_size=8, n_steps=3, seed=0, policy_kwargs={"net_arch": [8, 8]})
    model = DVMPC("MpcPolicy", env, plan_conservatism=0.5, **kwargs)
    model.learn(20)
    assert len(model.plan_states) == 20  # one row per control step
    s_star = np.array([[0.3, -0.5, 0.2, 1.0, -2.0, -1.3]], dtype=np.float32)
    model.plan_states = PlanStateBuffer(4, 6)
    model.plan_states.add(s_star)
    data = model.replay_buffer.sample(8)
    with th.random.fork_rng(devices=[]):
        parts = model.critic_loss(data)
    model.plan_conservatism = 0.0
    plain = model.critic_loss(data)
    with th.no_grad():
        v = model.policy.value_net(model.policy.value_input(data.observations))
        gap = model.policy.value_net(th.as_tensor(s_star)).mean() - v.mean()
        spread = model.n_step_target(data).std(correction=0)
    assert parts["plan_gap"].item() == pytest.approx(gap.item(), rel=1e-5)
    assert (parts["loss"] - plain["loss"]).item() == pytest.approx(0.5 * spread.item() * gap.item(), rel=1e-4, abs=1e-6)


def test_the_term_lowers_the_value_at_plan_states_relative_to_the_data(tmp_path) -> None:
    # The same data, weights and torch seed: 100 critic updates with the term leave V lower at a stored plan state than
    # 100 updates without it, while the fit on the data barely moves.
    env = gym.make(CARTPOLE)
    kwargs = dict(learning_starts=10_000, batch_size=16, n_steps=3, seed=1, policy_kwargs={"net_arch": [8, 8]})
    model = DVMPC("MpcPolicy", env, plan_conservatism=2.0, **kwargs).learn(100)  # data only: no update yet
    s_star = np.array([[0.2, 0.9, 0.4, 2.0, 4.0, 0.44]], dtype=np.float32)  # a swing the data (100 steps) never saw
    model.plan_states = PlanStateBuffer(1, 6)
    model.plan_states.add(s_star)
    start = {k: v.clone() for k, v in model.policy.state_dict().items()}
    values = {}
    for alpha in (2.0, 0.0):
        model.policy.load_state_dict(start)
        model.policy.optimizer = th.optim.Adam(model.policy.value_net.parameters(), lr=1e-3)
        model.plan_conservatism = alpha
        th.manual_seed(0)
        model.train(gradient_steps=100, batch_size=16)
        values[alpha] = model.policy.value_net(th.as_tensor(s_star)).item()
    assert values[2.0] < values[0.0]
    model.plan_conservatism = 2.0
    model.save(tmp_path / "m.zip")
    loaded = DVMPC.load(tmp_path / "m.zip")
    assert loaded.plan_conservatism == 2.0 and len(loaded.plan_states) == 0  # the plans are not saved; they refill
