"""Evaluation of MPC controllers on the UGV envs, shared by ``benchmarks/learning.py`` and ``benchmarks/demo.py``.

The evaluation set is the paper's three paths with their fixed starts (``straight`` 0.5 m to the left, ``curves`` and
``tight_turn`` on the reference), plus seeded spread starts on the same paths (``start="spread"``: ahead/behind,
both sides, heading and velocity errors). Training never uses these: it runs on ``path="random"``.

Score of a controller on an episode: ``(R - R_naive) / (R_expert - R_naive)``, 0 at Naive MPC's return, 1 at Expert
MPC's, with the baselines driven on the same episode (same path, start and tau).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_dvmpc import DVMPC, MpcPolicy
from sb3_dvmpc.mpc import MpcSettings
from ugv_envs.rewards import SPARSE_BOX, inside_box

ENV_IDS: dict[str, str] = {"dense": "ugv_envs:UGV/PathTracking-v0", "sparse": "ugv_envs:UGV/PathTrackingSparse-v0"}
EVAL_PATHS: tuple[str, ...] = ("straight", "curves", "tight_turn")
SPREAD_SEED_BASE = 10_000
"""Evaluation spread starts use reset seeds from here on (training seeds are small integers)."""
BOX = SPARSE_BOX
"""Half-width of the sparse reward's box, in m (``ugv_envs.rewards.SPARSE_BOX``; ``diagnose.py`` imports it from here)."""


@dataclass(frozen=True)
class EvalEpisode:
    """One evaluation episode: a path and either its fixed start (``seed=None``) or a seeded spread start."""

    path: str
    seed: int | None = None

    @property
    def name(self) -> str:
        return self.path if self.seed is None else f"{self.path}/spread{self.seed - SPREAD_SEED_BASE}"


def eval_episodes(n_spread: int = 2, paths: Sequence[str] = EVAL_PATHS) -> list[EvalEpisode]:
    """The fixed start of every path, then ``n_spread`` seeded spread starts per path."""
    fixed = [EvalEpisode(p) for p in paths]
    spread = [EvalEpisode(p, SPREAD_SEED_BASE + i) for p in paths for i in range(n_spread)]
    return fixed + spread


def make_eval_env(episode: EvalEpisode, reward: str = "dense", tau: float = 0.6) -> gym.Env:
    """The env of an evaluation episode (not wrapped: its own truncation ends the episode at the path's end)."""
    start = "fixed" if episode.seed is None else "spread"
    return gym.make(ENV_IDS[reward], path=episode.path, start=start, turn_time_constant=tau)


def run_episode(
    policy: MpcPolicy, episode: EvalEpisode, reward: str = "dense", tau: float = 0.6, record: bool = False
) -> dict[str, Any]:
    """Drive one evaluation episode with ``policy`` (its current mode and settings).

    :return: ``return``, ``steps``, ``terminated``, ``inside_box`` (fraction of steps with ``|x_e|, |y_e| <= 0.1``),
        ``lateral_rmse``, ``tracking_rmse``, ``failures``; with ``record`` also the per-step arrays ``pose``,
        ``reference_pose``, ``progress``, ``y_e``, ``x_e``.
    """
    env = make_eval_env(episode, reward, tau)
    obs, info = env.reset(seed=episode.seed)
    failures0 = policy.solver.n_failures
    total, steps, terminated, inside = 0.0, 0, False, 0
    traces: dict[str, list[Any]] = {k: [] for k in ("pose", "reference_pose", "progress", "x_e", "y_e")}
    sq_lat, sq_err = 0.0, 0.0
    done = False
    while not done:
        action, _ = policy.predict(obs, episode_start=np.array([steps == 0]))
        obs, r, terminated, truncated, info = env.step(action)
        total += float(r)
        steps += 1
        done = terminated or truncated
        inside += int(inside_box(info["x_e"], info["y_e"]))
        sq_lat += info["y_e"] ** 2
        sq_err += info["tracking_error"] ** 2
        if record:
            for k in traces:
                traces[k].append(np.asarray(info[k], dtype=float))
    out: dict[str, Any] = {
        "episode": episode.name,
        "return": total,
        "steps": steps,
        "terminated": bool(terminated),
        "inside_box": inside / steps,
        "lateral_rmse": float(np.sqrt(sq_lat / steps)),
        "tracking_rmse": float(np.sqrt(sq_err / steps)),
        "final_abs_y_e": abs(float(info["y_e"])),
        "failures": int(policy.solver.n_failures - failures0),
    }
    if record:
        out.update({k: np.array(v) for k, v in traces.items()})
    env.close()
    return out


def evaluate(
    policy: MpcPolicy, episodes: Sequence[EvalEpisode], reward: str = "dense", tau: float = 0.6, record: bool = False
) -> list[dict[str, Any]]:
    """:func:`run_episode` over a set of episodes."""
    return [run_episode(policy, e, reward, tau, record) for e in episodes]


YARDSTICK: dict[str, Any] = {"horizon": MpcSettings().horizon}
"""The MPC settings of the score's Naive and Expert: the classical controllers' defaults (``MpcSettings``' horizon
20), whatever horizon the learned policy plans with."""


def baseline_policy(mode: str, reward: str = "dense", tau: float = 0.6, **mpc_kwargs: Any) -> MpcPolicy:
    """An untrained ``MpcPolicy`` in a value-free mode (``naive`` or ``expert``), for the score's baselines, with the
    :data:`YARDSTICK` settings unless ``mpc_kwargs`` override them."""
    env = gym.make(ENV_IDS[reward], path="straight", turn_time_constant=tau)
    return DVMPC("MpcPolicy", env, policy_kwargs={"mode": mode, **YARDSTICK, **mpc_kwargs}).policy


def episode_scores(results: Sequence[dict], naive: Sequence[dict], expert: Sequence[dict]) -> np.ndarray:
    """Per-episode score ``(R - R_naive) / (R_expert - R_naive)`` (episodes in the same order in the three lists)."""
    r = np.array([x["return"] for x in results])
    rn = np.array([x["return"] for x in naive])
    re = np.array([x["return"] for x in expert])
    return (r - rn) / (re - rn)
