"""Save/load round trips (in the style of sb3-contrib's test_save_load.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_dvmpc import DVMPC, MpcPolicy
from sb3_dvmpc.mpc.value import flat_parameters

ENV_ID = "ugv_envs:UGV/PathTracking-v0"


def make_env(**kwargs) -> gym.Env:
    return gym.make(ENV_ID, max_episode_steps=40, **kwargs)


def closed_loop_actions(model: DVMPC, steps: int = 15, seed: int = 3) -> np.ndarray:
    """Actions of the model driving a fresh "curves" episode (warm starts included)."""
    env = make_env(path="curves")
    obs, _ = env.reset(seed=seed)
    actions = []
    for t in range(steps):
        action, _ = model.predict(obs, episode_start=np.array([t == 0]), deterministic=True)
        actions.append(action)
        obs, *_ = env.step(action)
    return np.array(actions)


@pytest.fixture(scope="module")
def trained() -> DVMPC:
    model = DVMPC(
        "MpcPolicy",
        make_env(),
        learning_starts=20,
        batch_size=16,
        seed=0,
        gate_every=0,  # the MPC acts with the critic's weights: the save must carry both the same
        policy_kwargs={"net_arch": [16, 16], "horizon": 15, "sqp_iterations": 2},
    )
    return model.learn(60)


def test_save_load_identical_predict_and_state(trained, tmp_path):
    trained.save(tmp_path / "model.zip")
    loaded = DVMPC.load(tmp_path / "model.zip", env=make_env())
    for name, value in trained.policy.state_dict().items():
        th.testing.assert_close(loaded.policy.state_dict()[name], value, rtol=0, atol=0)
    np.testing.assert_array_equal(
        np.asarray(loaded.policy.solver.value_parameters, dtype=np.float64).ravel(),
        trained.policy.value_net.mpc_parameters(),
    )
    for attr in ("gamma", "tau", "beta", "weight_decay", "n_steps", "batch_size", "num_timesteps", "_n_updates"):
        assert getattr(loaded, attr) == getattr(trained, attr), attr
    assert loaded.policy.settings == trained.policy.settings
    np.testing.assert_array_equal(closed_loop_actions(loaded), closed_loop_actions(trained))
    # The optimizer state round-trips too, so learning continues where it stopped.
    opt_a, opt_b = trained.policy.optimizer.state_dict(), loaded.policy.optimizer.state_dict()
    for key in opt_a["state"]:
        th.testing.assert_close(opt_a["state"][key]["exp_avg"], opt_b["state"][key]["exp_avg"])


def test_critic_aliases_are_the_policy_modules_and_are_not_pickled(trained, tmp_path):
    """As SAC's ``actor``/``critic``: aliases of the policy's modules, saved once, in the policy's state dict."""
    import zipfile

    assert trained.critic is trained.policy.value_net and trained.critic_target is trained.policy.value_target
    trained.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        data = archive.read("data").decode()
    assert '"critic"' not in data and '"critic_target"' not in data
    loaded = DVMPC.load(tmp_path / "model.zip")
    assert loaded.critic is loaded.policy.value_net and loaded.critic_target is loaded.policy.value_target


def test_load_without_env_predicts(trained, tmp_path):
    trained.save(tmp_path / "model.zip")
    loaded = DVMPC.load(tmp_path / "model.zip")
    np.testing.assert_array_equal(closed_loop_actions(loaded, steps=5), closed_loop_actions(trained, steps=5))


def test_learn_continues_after_load(trained, tmp_path):
    trained.save(tmp_path / "model.zip")
    loaded = DVMPC.load(tmp_path / "model.zip", env=make_env())
    n_updates = loaded._n_updates
    loaded.learn(20, reset_num_timesteps=False)
    assert loaded.num_timesteps == trained.num_timesteps + 20
    assert loaded._n_updates == n_updates + 20


def test_mode_switch_survives_save_load(tmp_path):
    model = DVMPC("MpcPolicy", make_env(), seed=0, policy_kwargs={"net_arch": [8]})
    model.policy.mode = "dmpc"
    model.save(tmp_path / "m.zip")
    loaded = DVMPC.load(tmp_path / "m.zip")
    assert loaded.policy.mode == "dmpc"
    np.testing.assert_array_equal(closed_loop_actions(loaded, steps=5), closed_loop_actions(model, steps=5))


def test_replay_buffer_round_trip(trained, tmp_path):
    trained.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = DVMPC.load(_saved(trained, tmp_path))
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    a, b = trained.replay_buffer, loaded.replay_buffer
    assert (a.pos, a.full, a.n_steps, a.gamma) == (b.pos, b.full, b.n_steps, b.gamma)
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.random.seed(0)
    sa = a.sample(8)
    np.random.seed(0)
    sb = b.sample(8)
    for x, y in zip(sa, sb, strict=True):
        th.testing.assert_close(x, y)


def _saved(model: DVMPC, tmp_path) -> str:
    path = tmp_path / "model.zip"
    model.save(path)
    return str(path)


def test_policy_save_load(trained, tmp_path):
    trained.policy.save(tmp_path / "policy.pth")
    policy = MpcPolicy.load(tmp_path / "policy.pth")
    assert policy.mode == trained.policy.mode
    np.testing.assert_array_equal(flat_parameters(policy.value_net), flat_parameters(trained.policy.value_net))
    obs, _ = make_env(path="straight").reset(seed=0)
    trained.policy.reset()
    a, _ = trained.policy.predict(obs, episode_start=np.array([True]))
    b, _ = policy.predict(obs, episode_start=np.array([True]))
    np.testing.assert_array_equal(a, b)


def test_clone_copies_the_critic_into_another_actor_and_shares_nothing(trained):
    policy = trained.policy
    rng_before = th.random.get_rng_state()
    copy = policy.clone("dmpc", horizon=4, reward_weight=0.5)
    # Building the copy's networks did not move torch's global generator (training runs stay reproducible).
    assert th.equal(th.random.get_rng_state(), rng_before)
    assert copy.mode == "dmpc" and copy.settings.horizon == 4 and copy.settings.reward_weight == 0.5
    assert policy.settings.horizon == 15 and policy.settings.reward_weight == 0.0
    for name, value in policy.state_dict().items():
        th.testing.assert_close(copy.state_dict()[name], value, rtol=0, atol=0)
    np.testing.assert_array_equal(copy.solver.value_parameters, policy.solver.value_parameters)
    # The copy has its own networks and solver: changing it leaves the original as it was.
    with th.no_grad():
        next(copy.value_net.parameters()).add_(1.0)
    copy.sync_mpc()
    assert not np.array_equal(copy.solver.value_parameters, policy.solver.value_parameters)
    np.testing.assert_array_equal(policy.solver.value_parameters, policy.value_net.mpc_parameters())
    assert copy.solver is not policy.solver and copy.prediction_model == policy.prediction_model
    with pytest.raises(ValueError, match="Unknown MPC setting"):
        policy.clone(horizn=3)
