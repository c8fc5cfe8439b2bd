"""Does the classical MPC swing the cart-pole up? Expert and Naive MPC from the hanging starts, with and without the
actuator lag (slow: about a minute). Run as a script to print the whole table::

    .venv/bin/python tests/test_cartpole_swingup.py

A swing-up succeeds when the episode runs its full 10 s on the rail and ``cos theta > 0.95`` during its whole last 5 s
(``cartpole_envs.success.held_upright``, the benchmarks' measure too).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from cartpole_envs.success import first_upright_time, held_upright
from sb3_dvmpc import DVMPC
from sb3_dvmpc.evaluation import run_episodes

N_STARTS = 10


def swing_up(mode: str, tau: float, horizon: int, n: int = N_STARTS, **settings: Any) -> dict[str, float]:
    """Success rate, mean return, mean time to first reach ``cos theta > 0.95`` and the MPC's step times over ``n``
    seeded hanging starts (seed 0, then the env's generator)."""
    env = gym.make("cartpole_envs:CartPole/SwingUp-v0", force_time_constant=tau)
    policy = DVMPC("MpcPolicy", env, policy_kwargs={"mode": mode, "horizon": horizon, **settings}).policy
    records = run_episodes(policy, env, n, seed=0, info_keys=("theta",), record_plans=True)
    held, first_up, times = [], [], []
    for r in records:
        held.append(held_upright(r.trace("theta"), r.length, r.terminated))
        first_up.append(first_upright_time(r.trace("theta")))
        times += [m.solve_time for m in r.mpc_steps]
    return {
        "success": float(np.mean(held)),
        "return": float(np.mean([r.episode_return for r in records])),
        "first_up_s": float(np.nanmean(first_up)) if np.isfinite(first_up).any() else float("nan"),
        "failures": float(sum(r.mpc_failures or 0 for r in records)),
        "step_ms": 1e3 * float(np.mean(times)),
        "step_p95_ms": 1e3 * float(np.percentile(times, 95)),
    }


def test_held_upright_needs_the_full_episode_and_the_last_five_seconds_upright() -> None:
    up, down = [0.0] * 200, [3.0] * 200
    assert held_upright(down[:100] + up[:100])
    assert not held_upright(down[:101] + up[:99])
    assert not held_upright(up[:150])  # short: it left the rail
    assert not held_upright(up, terminated=True)
    assert not held_upright(up[:199] + [0.4])  # cos 0.4 = 0.92 < 0.95 at the last step


@pytest.mark.slow
@pytest.mark.parametrize("tau", [0.0, 0.1])
def test_expert_mpc_swings_up_from_every_hanging_start(tau: float) -> None:
    torch.set_num_threads(1)
    result = swing_up("expert", tau, horizon=40)
    assert result["success"] == 1.0 and result["failures"] == 0, result


@pytest.mark.slow
def test_naive_mpc_swings_up_without_the_lag() -> None:
    torch.set_num_threads(1)
    assert swing_up("naive", 0.0, horizon=60)["success"] >= 0.8


GRID: tuple[tuple[str, float, int, int], ...] = (
    ("expert", 0.0, 20, 1), ("expert", 0.0, 40, 1), ("expert", 0.0, 60, 1), ("expert", 0.0, 40, 3),
    ("expert", 0.05, 40, 1), ("expert", 0.1, 20, 1), ("expert", 0.1, 40, 1), ("expert", 0.1, 60, 1),
    ("expert", 0.1, 40, 3), ("expert", 0.15, 40, 1), ("expert", 0.2, 40, 1), ("expert", 0.2, 40, 3),
    ("naive", 0.0, 20, 1), ("naive", 0.0, 40, 1), ("naive", 0.0, 60, 1), ("naive", 0.0, 60, 3),
    ("naive", 0.05, 60, 1), ("naive", 0.1, 40, 1), ("naive", 0.1, 60, 1),
)  # fmt: skip
"""(mode, tau, N, SQP iterations) of the table the script prints."""


if __name__ == "__main__":
    torch.set_num_threads(1)
    print(f"{'mode':7s} {'tau':>5s} {'N':>3s} {'it':>2s} {'success':>8s} {'return':>8s} {'up at':>6s} {'fails':>5s} "
          f"{'step ms':>8s} {'p95 ms':>7s}")  # fmt: skip
    for mode, tau, horizon, iterations in GRID:
        r = swing_up(mode, tau, horizon, sqp_iterations=iterations)
        print(
            f"{mode:7s} {tau:5.2f} {horizon:3d} {iterations:2d} {r['success']:8.0%} {r['return']:8.2f} "
            f"{r['first_up_s']:5.2f}s {r['failures']:5.0f} {r['step_ms']:8.2f} {r['step_p95_ms']:7.2f}",
            flush=True,
        )
