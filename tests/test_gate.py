"""Gated actor updates (sb3_dvmpc.gate): the MPC takes the critic's weights only when they drive no worse."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_dvmpc import DVMPC
from sb3_dvmpc.evaluation import run_episodes
from sb3_dvmpc.gate import ActorGate

ENV_ID = "ugv_envs:UGV/PathTracking-v0"
STEPS = 30  # episode length of every env here


def make_env() -> gym.Env:
    return gym.make(ENV_ID, max_episode_steps=STEPS)


def make_model(**kwargs) -> DVMPC:
    defaults = dict(learning_starts=10, batch_size=16, seed=0, n_steps=3, policy_kwargs={"net_arch": [16, 16]})
    return DVMPC("MpcPolicy", make_env(), **{**defaults, **kwargs})


def mean_return(model: DVMPC, theta: np.ndarray, seed: int, episodes: int) -> float:
    policy = model.policy.clone()
    policy.set_actor_parameters(theta)
    return float(np.mean([r.episode_return for r in run_episodes(policy, make_env(), episodes, seed=seed)]))


def spoil(model: DVMPC) -> None:
    """Make the critic's value very steep in the heading and the rates: a 5-step plan on it barely turns (its peak stays
    at the goal by construction, so the spoiling must be in the curvature)."""
    with th.no_grad():
        model.policy.value_net.first.weight[:, 2:].mul_(100.0)


def test_worse_weights_are_refused_and_equal_ones_taken() -> None:
    model = make_model()
    start = model.policy.actor_parameters.clone()
    gate = ActorGate(make_env(), n_episodes=2, seed=7)
    tie = gate.decide(model.policy, steps=0)  # the critic's weights are the actor's: a tie, taken
    assert tie.accepted and tie.candidate == tie.incumbent == gate.best
    assert gate.env_steps == 2 * 2 * STEPS  # the incumbent's and the candidate's two episodes
    spoil(model)
    bad = gate.decide(model.policy, steps=100)
    spoiled = model.policy.value_net.mpc_parameters()
    # The gate's figures are those of the same weights driven on the same starts by hand.
    assert bad.candidate == pytest.approx(mean_return(model, spoiled, seed=7, episodes=2), abs=1e-9)
    assert bad.incumbent == pytest.approx(mean_return(model, start.numpy(), seed=7, episodes=2), abs=1e-9)
    assert bad.candidate < bad.incumbent and not bad.accepted
    assert len(bad.candidate_returns) == 2 and np.mean(bad.candidate_returns) == pytest.approx(bad.candidate, rel=1e-12)
    assert th.equal(model.policy.actor_parameters, start)  # the MPC still acts with the start's weights
    np.testing.assert_array_equal(model.policy.solver.value_parameters, start.numpy())
    # A tolerance as large as the loss lets it through; the best stays the best accepted return.
    loose = ActorGate(make_env(), n_episodes=2, seed=7, tolerance=1.01 * (bad.incumbent - bad.candidate) / abs(bad.incumbent))
    loose.incumbent = loose.best = bad.incumbent
    taken = loose.decide(model.policy, steps=200)
    assert taken.accepted and loose.best == bad.incumbent and loose.incumbent == taken.candidate
    np.testing.assert_array_equal(model.policy.actor_parameters.numpy(), spoiled)


def test_a_candidate_that_passes_the_fixed_starts_is_confirmed_on_fresh_ones() -> None:
    model = make_model()
    start = model.policy.actor_parameters.clone()
    gate = ActorGate(make_env(), n_episodes=1, seed=7, confirm_episodes=2)
    gate.incumbent = gate.best = -1e9  # every candidate passes the fixed starts
    tie = gate.decide(model.policy, steps=0)  # the actor's own weights: a tie on the fresh starts too, taken
    assert tie.accepted and tie.confirm_candidate == tie.confirm_incumbent and len(tie.confirm_candidate) == 2
    assert gate.env_steps == (1 + 2 + 2) * STEPS
    spoil(model)
    gate.incumbent = gate.best = -1e9
    bad = gate.decide(model.policy, steps=100)
    spoiled = model.policy.value_net.mpc_parameters()
    assert not bad.accepted and np.mean(bad.confirm_candidate) < np.mean(bad.confirm_incumbent)
    assert th.equal(model.policy.actor_parameters, start)
    # The second confirmation drives a new block of starts (seed + 2,000), both weights from the same ones.
    assert np.mean(bad.confirm_candidate) == pytest.approx(mean_return(model, spoiled, seed=7 + 2_000, episodes=2), abs=1e-9)
    assert np.mean(bad.confirm_incumbent) == pytest.approx(mean_return(model, start.numpy(), seed=7 + 2_000, episodes=2),
                                                           abs=1e-9)  # fmt: skip
    assert np.mean(tie.confirm_incumbent) == pytest.approx(mean_return(model, start.numpy(), seed=7 + 1_000, episodes=2),
                                                           abs=1e-9)  # fmt: skip
    with pytest.raises(ValueError, match="gate_confirm_episodes=-1 is invalid"):
        make_model(gate_confirm_episodes=-1)


def test_dvmpc_gates_between_evaluations_and_counts_their_steps(tmp_path) -> None:
    model = make_model(gate_every=60, gate_episodes=1, gate_confirm_episodes=1)
    start = model.policy.actor_parameters.clone()
    model.learn(59)
    # Before the first gate the critic has learnt, but the MPC still acts with the start's weights.
    assert model.gate is not None and not model.gate.history
    assert not np.allclose(model.policy.value_net.mpc_parameters(), start.numpy())
    assert th.equal(model.policy.actor_parameters, start)
    model.learn(70, reset_num_timesteps=False)
    steps = [d.steps for d in model.gate.history]
    # The start once, each candidate, and both weights at each confirmation (a candidate that passed).
    confirmations = sum(len(d.confirm_candidate) + len(d.confirm_incumbent) for d in model.gate.history)
    assert all(len(d.confirm_candidate) == int(d.candidate >= d.best) for d in model.gate.history)
    assert steps == [60, 120] and model.gate.env_steps == STEPS * (1 + len(steps) + confirmations)
    for d in model.gate.history:
        assert d.accepted == (d.candidate >= d.best)
    model.save(tmp_path / "gated.zip")
    loaded = DVMPC.load(tmp_path / "gated.zip", env=make_env())
    # The loaded model acts with the actor's weights, not the critic's, and keeps the gate's record.
    assert th.equal(loaded.policy.actor_parameters, model.policy.actor_parameters)
    np.testing.assert_array_equal(loaded.policy.solver.value_parameters, model.policy.actor_parameters.numpy())
    assert [vars(d) for d in loaded.gate.history] == [vars(d) for d in model.gate.history]
    loaded.learn(60, reset_num_timesteps=False)  # its gate's env is rebuilt
    assert len(loaded.gate.history) == 3


def test_gates_double_from_the_first_up_to_gate_every() -> None:
    model = make_model(gate_every=80, gate_first=20, gate_episodes=1)
    assert [model.gate_interval(last) for last in (0, 20, 40, 80, 160)] == [20, 20, 40, 80, 80]
    model.learn(170)
    assert [d.steps for d in model.gate.history] == [20, 40, 80, 160]
    # The defaults: the first gate at 1,000 steps, then 2,000, 4,000 and every 4,000, on 10 starts.
    default = DVMPC("MpcPolicy", make_env())
    assert (default.gate_every, default.gate_first, default.gate_episodes) == (4000, 1000, 10)
    assert [default.gate_interval(last) for last in (0, 1000, 2000, 4000, 8000)] == [1000, 1000, 2000, 4000, 4000]


def test_ungated_actor_takes_every_update() -> None:
    model = make_model(gate_every=0)
    model.learn(40)
    np.testing.assert_array_equal(model.policy.actor_parameters.numpy(), model.policy.value_net.mpc_parameters())
    assert model.gate is None


def test_old_state_dicts_act_with_their_critic() -> None:
    model = make_model()
    spoil(model)
    state = {k: v for k, v in model.policy.state_dict().items() if k != "actor_parameters"}  # saved before the actor
    fresh = make_model()
    fresh.policy.load_state_dict(state)
    np.testing.assert_array_equal(fresh.policy.actor_parameters.numpy(), model.policy.value_net.mpc_parameters())


def test_a_gate_without_an_env_to_copy_is_switched_off_with_a_warning(tmp_path) -> None:
    env = make_env().unwrapped  # no spec: gymnasium cannot make another
    env.spec = None
    with pytest.warns(UserWarning, match=r"gate \(gate_every=100\) is off.*no spec"):
        model = DVMPC("MpcPolicy", env, gate_every=100, learning_starts=10, batch_size=16)
    assert model.gate_every == 0
    model.learn(20)  # trains ungated: the MPC takes every update
    np.testing.assert_array_equal(model.policy.actor_parameters.numpy(), model.policy.value_net.mpc_parameters())
    assert DVMPC("MpcPolicy", env, gate_every=100, gate_env=make_env()).gate_every == 100  # its own env: gated
    model.save(tmp_path / "ungated.zip")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a loaded ungated model does not warn again
        assert DVMPC.load(tmp_path / "ungated.zip", env=env).gate_every == 0


@pytest.mark.parametrize("bad", [{"gate_every": -1}, {"gate_first": 0}, {"gate_episodes": 0}, {"gate_tolerance": -0.1}])
def test_bad_gate_arguments_are_refused(bad) -> None:
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        make_model(**bad)


def test_the_gates_episodes_are_stored_in_the_replay_and_end_no_training_window() -> None:
    model = make_model(gate_every=20, gate_first=20, gate_episodes=1, learning_starts=15)
    model.learn(20)
    (decision,) = model.gate.history
    buffer = model.replay_buffer
    # 20 training steps, then the incumbent's and the candidate's episode of STEPS steps each.
    assert buffer.pos == 20 + 2 * STEPS and model.gate.env_steps == 2 * STEPS
    assert buffer.timeouts[19, 0] and not buffer.dones[19, 0]  # the interrupted training episode: bootstrapped there
    # The stored episodes are those the gate drove: their returns are the gate's, the incumbent's first.
    incumbent, candidate = slice(20, 20 + STEPS), slice(20 + STEPS, 20 + 2 * STEPS)
    assert buffer.rewards[incumbent, 0].sum() == pytest.approx(decision.incumbent, rel=1e-5)
    assert buffer.rewards[candidate, 0].sum() == pytest.approx(decision.candidate, rel=1e-5)
    np.testing.assert_array_equal(buffer.next_observations[candidate, 0][:-1], buffer.observations[candidate, 0][1:])
    first = make_env().reset(seed=model.gate.seed)[0]  # both from the gate's seeded start
    np.testing.assert_allclose(buffer.observations[[20, 20 + STEPS], 0], [first, first], rtol=0, atol=1e-6)
    assert buffer.dones[20 + 2 * STEPS - 1, 0] and buffer.timeouts[20 + 2 * STEPS - 1, 0]  # the time limit ends it
    # A window from the training step before the gate stops there: its return is that step's reward alone.
    sample = buffer._get_samples(np.array([19]))  # (and its mirror image)
    np.testing.assert_allclose(sample.rewards.numpy().ravel(), buffer.rewards[19, 0], rtol=1e-6)
    np.testing.assert_allclose(sample.discounts.numpy().ravel(), model.gamma, rtol=1e-6)
    off = make_model(gate_every=20, gate_first=20, gate_episodes=1, learning_starts=15, gate_to_replay=False)
    off.learn(20)
    assert off.replay_buffer.pos == 20



def test_a_training_step_that_ended_its_episode_keeps_its_flags_at_a_gate() -> None:
    model = make_model(gate_every=20, gate_first=20, gate_episodes=1, learning_starts=15)
    model.learn(20)  # sets the buffer up; then a terminal step as the last stored one
    buffer = model.replay_buffer
    buffer.dones[buffer.pos - 1], buffer.timeouts[buffer.pos - 1] = True, False
    last, steps = buffer.pos - 1, []
    run_episodes(model.policy.clone(), make_env(), 1, seed=3, callback=steps.append)
    model._store_gate_steps(steps)
    assert buffer.dones[last, 0] and not buffer.timeouts[last, 0]  # still a termination: not bootstrapped
    assert buffer.pos == last + 1 + STEPS


def test_several_training_envs_keep_the_gates_episodes_out_with_a_warning() -> None:
    from stable_baselines3.common.env_util import make_vec_env

    with pytest.warns(UserWarning, match="gate_to_replay: the gate's episodes are not stored with 2 training envs"):
        model = DVMPC("MpcPolicy", make_vec_env(make_env, n_envs=2), gate_every=20, gate_first=20, gate_episodes=1,
                      learning_starts=15, batch_size=16)  # fmt: skip
    model.learn(40)
    assert model.gate.history and model.replay_buffer.pos == 20  # 40 steps in rows of two envs, no gate steps
