"""The less-used options do what their docstrings say: the QP plugin's options, the warm start's tolerance, the
Gauss-Newton value curvature's floor, torch's threads during learn(), the value's output scale and the critic's
optimizer."""

from __future__ import annotations

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from cartpole_envs.prediction import CartPolePredictionModel
from sb3_dvmpc import DVMPC
from sb3_dvmpc.mpc import MpcSettings, MpcSolver
from sb3_dvmpc.mpc.costs import CostBuilder
from sb3_dvmpc.mpc.transcription import qp_options
from sb3_dvmpc.mpc.value import ValueNet, ValueSpec, casadi_value_expr

CARTPOLE = "cartpole_envs:CartPole/SwingUp-v0"


def test_qp_options_merge_over_the_defaults_and_reach_the_plugin() -> None:
    model = CartPolePredictionModel()
    opts = qp_options(model, MpcSettings(horizon=10, qp_options={"hpipm": {"iter_max": 7}}))
    assert opts["hpipm"]["iter_max"] == 7 and opts["hpipm"]["mode"] == "speed_abs"  # merged, not replaced
    obs = np.array([0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert MpcSolver(model, MpcSettings(mode="naive", horizon=10)).step(obs).success
    # An option HPIPM does not know is refused by the plugin itself: the options are what the solver is built with.
    bad = MpcSolver(model, MpcSettings(mode="naive", horizon=10, qp_options={"hpipm": {"not_an_hpipm_option": 1}}))
    with pytest.raises(RuntimeError, match="Unknown option"):
        bad.step(obs)


def test_the_warm_start_is_kept_within_its_tolerance_only() -> None:
    env = gym.make(CARTPOLE)
    obs, _ = env.reset(seed=0)
    for tolerance, expected in ((0.2, False), (1.0, True)):
        solver = MpcSolver(CartPolePredictionModel(), MpcSettings(mode="naive", horizon=10, warm_start_tolerance=tolerance))
        assert not solver.step(obs).warm_started  # nothing to start from
        assert solver.step(obs).warm_started  # the same state: the shifted plan's state 1 is one step off, well within
        pushed = obs.copy()
        pushed[3] += 0.5  # the cart 0.5 m/s faster than the plan predicted: outside 0.2, inside 1.0
        assert bool(solver.step(pushed).warm_started) is expected


@pytest.mark.parametrize("floor", [0.05, 0.5])
def test_the_gauss_newton_value_curvature_is_floored(floor: float) -> None:
    model = CartPolePredictionModel(value_energy=False)  # five value inputs
    settings = MpcSettings(mode="tdmpc", horizon=5, value_curvature="gauss_newton", value_curvature_floor=floor)
    spec = ValueSpec(model.n_value, (4,))
    fn = CostBuilder(model, settings, spec).value_terminal_function()
    x, g_v = np.array([0.1, 0.2, 0.3, 0.4]), np.array([1.0, 0.5, -0.2, 0.3, 0.1])
    for v in (-1e-4, -2.0):  # c = -disc V below and above the floor
        c, g, h = (np.array(out) for out in fn(x, ca.DM(0, 1), 1.0, v, g_v, np.zeros((5, 5))))
        np.testing.assert_allclose(h, g @ g.T / (2 * max(c.item(), floor)), rtol=1e-12)


def test_learn_runs_torch_on_its_threads_and_restores_them() -> None:
    seen = []

    class Threads(BaseCallback):
        def _on_step(self) -> bool:
            seen.append(th.get_num_threads())
            return True

    before = th.get_num_threads()
    model = DVMPC("MpcPolicy", gym.make(CARTPOLE), torch_threads=1, learning_starts=5, batch_size=4)
    model.learn(10, callback=Threads())
    assert set(seen) == {1} and th.get_num_threads() == before


@pytest.mark.parametrize("output", ["nonpositive", "linear"])
def test_the_output_scale_multiplies_the_value(output: str) -> None:
    th.manual_seed(0)  # a linear output can come near 0, where float32's relative error is large: fixed inputs
    one = ValueNet(ValueSpec(3, (8,), output=output))
    three = ValueNet(ValueSpec(3, (8,), output=output, output_scale=3.0))
    three.load_state_dict(one.state_dict())
    s = th.randn(6, 3)
    with th.no_grad():
        np.testing.assert_allclose(three(s).numpy(), 3.0 * one(s).numpy(), rtol=1e-6, atol=1e-6)
    theta = one.mpc_parameters()
    expr = float(casadi_value_expr(three.spec, ca.DM(s[0].numpy().astype(float)), ca.DM(theta)))
    assert expr == pytest.approx(3.0 * one(s[:1])[0].item(), rel=1e-5, abs=1e-6)


def test_the_critic_takes_the_given_optimizer(tmp_path) -> None:
    kwargs = {"optimizer_class": th.optim.SGD, "optimizer_kwargs": {"momentum": 0.5}}
    model = DVMPC("MpcPolicy", gym.make(CARTPOLE), learning_rate=0.01, policy_kwargs=kwargs)
    opt = model.policy.optimizer
    assert isinstance(opt, th.optim.SGD) and opt.param_groups[0]["momentum"] == 0.5 and opt.param_groups[0]["lr"] == 0.01
    model.save(tmp_path / "m.zip")
    assert isinstance(DVMPC.load(tmp_path / "m.zip").policy.optimizer, th.optim.SGD)


def test_importing_the_package_sets_no_environment_variable() -> None:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    code = "import os, sb3_dvmpc, sb3_dvmpc.mpc.value, sb3_dvmpc.mpc.sqp; print(os.environ.get('OPENBLAS_NUM_THREADS'))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "None"


CASES = [(1, None, "1"), (2, None, "2"), (1, "3", "3"), (None, None, None)]  # (blas_threads, the user's variable, after)


@pytest.mark.parametrize(("threads", "preset", "expected"), CASES)
def test_the_first_solver_sets_the_blas_threads_unless_the_user_did(threads, preset, expected, monkeypatch) -> None:
    import os

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    if preset is not None:
        monkeypatch.setenv("OPENBLAS_NUM_THREADS", preset)
    MpcSolver(CartPolePredictionModel(), MpcSettings(mode="naive", horizon=5, blas_threads=threads))
    assert os.environ.get("OPENBLAS_NUM_THREADS") == expected


@pytest.mark.parametrize("threads", [0, -1, 1.5, True, "1"])
def test_blas_threads_must_be_none_or_a_positive_int(threads) -> None:
    with pytest.raises(ValueError, match=rf"MpcSettings.blas_threads={threads!r} must be None or an int >= 1"):
        MpcSettings(blas_threads=threads)
