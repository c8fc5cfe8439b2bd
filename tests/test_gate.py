"""Gated actor updates (sb3_dvmpc.gate): the MPC takes the critic's weights only when they drive no worse."""

from __future__ import annotations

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
    assert th.equal(model.policy.actor_parameters, start)  # the MPC still acts with the start's weights
    np.testing.assert_array_equal(model.policy.solver.value_parameters, start.numpy())
    # A tolerance as large as the loss lets it through; the best stays the best accepted return.
    loose = ActorGate(make_env(), n_episodes=2, seed=7, tolerance=1.01 * (bad.incumbent - bad.candidate) / abs(bad.incumbent))
    loose.incumbent = loose.best = bad.incumbent
    taken = loose.decide(model.policy, steps=200)
    assert taken.accepted and loose.best == bad.incumbent and loose.incumbent == taken.candidate
    np.testing.assert_array_equal(model.policy.actor_parameters.numpy(), spoiled)


def test_dvmpc_gates_between_evaluations_and_counts_their_steps(tmp_path) -> None:
    model = make_model(gate_every=60, gate_episodes=1)
    start = model.policy.actor_parameters.clone()
    model.learn(59)
    # Before the first gate the critic has learnt, but the MPC still acts with the start's weights.
    assert model.gate is not None and not model.gate.history
    assert not np.allclose(model.policy.value_net.mpc_parameters(), start.numpy())
    assert th.equal(model.policy.actor_parameters, start)
    model.learn(70, reset_num_timesteps=False)
    steps = [d.steps for d in model.gate.history]
    assert steps == [60, 120] and model.gate.env_steps == STEPS * (1 + len(steps))  # the start once, each candidate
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


def test_ungated_actor_takes_every_update() -> None:
    model = make_model()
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


def test_a_gate_without_an_env_to_copy_is_refused_at_construction() -> None:
    env = make_env().unwrapped  # no spec: gymnasium cannot make another
    env.spec = None
    with pytest.raises(ValueError, match="gate_every=100 needs a gate_env"):
        DVMPC("MpcPolicy", env, gate_every=100)
    DVMPC("MpcPolicy", env, gate_every=100, gate_env=make_env())  # with its own env it is fine


@pytest.mark.parametrize("bad", [{"gate_every": -1}, {"gate_episodes": 0}, {"gate_tolerance": -0.1}])
def test_bad_gate_arguments_are_refused(bad) -> None:
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        make_model(**bad)
