"""The UGV evaluation set, its episodes driven through :mod:`sb3_dvmpc.evaluation`, the yardsticks and the score.

The evaluation set is the paper's three paths with their fixed starts (``straight`` 0.5 m to the left, ``curves`` and
``tight_turn`` on the reference), plus seeded spread starts on the same paths (``start="spread"``: ahead/behind,
both sides, heading and velocity errors). Training never uses these: it runs on ``path="random"``.

Score of a controller on an episode: ``(R - R_naive) / (R_expert - R_naive)``, 0 at Naive MPC's return, 1 at Expert
MPC's, with the yardsticks driven on the same episode (same path, start and tau).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_dvmpc import DVMPC, MpcPolicy
from sb3_dvmpc.evaluation import EpisodeRecord, run_episode
from sb3_dvmpc.mpc import MpcSettings
from ugv_envs.prediction import LaggedUGVPredictionModel
from ugv_envs.rewards import SPARSE_BOX, inside_box

ENV_IDS: dict[str, str] = {"dense": "ugv_envs:UGV/PathTracking-v0", "sparse": "ugv_envs:UGV/PathTrackingSparse-v0"}
EVAL_PATHS: tuple[str, ...] = ("straight", "curves", "tight_turn")
SPREAD_SEED_BASE = 10_000
"""Evaluation spread starts use reset seeds from here on (training seeds are small integers)."""
BOX = SPARSE_BOX
"""Half-width of the sparse reward's box, in m (``ugv_envs.rewards.SPARSE_BOX``)."""
TRACKING_KEYS: tuple[str, ...] = ("x_e", "y_e", "tracking_error")
"""The info entries every evaluation episode keeps (its summary is computed from them)."""
TRACE_KEYS: tuple[str, ...] = ("pose", "reference_pose", "progress", "x_e", "y_e")
"""The per-step traces an evaluation keeps with ``record=True`` (the driven paths and the error along the path)."""

EnvWrapper = Callable[[gym.Env], gym.Env | VecEnv]
"""What an agent needs around an evaluation env, e.g. a ``VecNormalize`` with a model's observation statistics."""


@dataclass(frozen=True)
class EvalEpisode:
    """One evaluation episode: a path and either its fixed start (``seed=None``) or a seeded spread start."""

    path: str
    seed: int | None = None

    @property
    def name(self) -> str:
        return self.path if self.seed is None else f"{self.path}/spread{self.seed - SPREAD_SEED_BASE}"


def eval_episodes(n_spread: int = 2, paths: Sequence[str] = EVAL_PATHS) -> list[EvalEpisode]:
    """The fixed start of every path, then ``n_spread`` seeded spread starts per path. A ``"random"`` path has no
    fixed start (its path is drawn at reset): it gets ``n_spread + 1`` seeded episodes, each a path and start drawn
    from its seed, which training (seeded with small integers) never draws."""
    fixed = [EvalEpisode(p) for p in paths if p != "random"]
    spread = [EvalEpisode(p, SPREAD_SEED_BASE + i) for p in paths for i in range(n_spread + (p == "random"))]
    return fixed + spread


def make_eval_env(episode: EvalEpisode, reward: str = "dense", tau: float = 0.6, **env_kwargs: Any) -> gym.Env:
    """The env of an evaluation episode (not wrapped: its own truncation ends the episode at the path's end);
    ``env_kwargs`` are further env arguments (e.g. ``episode_duration`` for short smoke runs)."""
    start = "fixed" if episode.seed is None else "spread"
    return gym.make(ENV_IDS[reward], path=episode.path, start=start, turn_time_constant=tau, **env_kwargs)


def drive(
    agent: Any,
    episode: EvalEpisode,
    reward: str = "dense",
    tau: float = 0.6,
    info_keys: Sequence[str] = TRACKING_KEYS,
    wrap_env: EnvWrapper | None = None,
    record_plans: bool = False,
    **env_kwargs: Any,
) -> EpisodeRecord:
    """One evaluation episode of any agent (an SB3 model or an MPC policy), recording ``info_keys`` at every step (and
    with ``record_plans`` an MPC's plans); ``wrap_env`` puts what the agent needs around the env."""
    env = make_eval_env(episode, reward, tau, **env_kwargs)
    venv = wrap_env(env) if wrap_env else env
    try:
        return run_episode(agent, venv, seed=episode.seed, info_keys=info_keys, record_plans=record_plans)
    finally:
        venv.close()


def _sequential_sum(x: np.ndarray) -> float:
    # Added up in step order (not numpy's pairwise sum), as the benchmarks' results were computed.
    return float(np.add.accumulate(x)[-1])


def episode_summary(record: EpisodeRecord, name: str, traces: Sequence[str] = ()) -> dict[str, Any]:
    """The metrics of an evaluation episode (it must have kept :data:`TRACKING_KEYS`).

    :return: ``episode``, ``return``, ``steps``, ``terminated``, ``inside_box`` (fraction of steps with ``|x_e|, |y_e|
        <= 0.1``), ``lateral_rmse``, ``tracking_rmse``, ``final_abs_y_e``, ``failures`` (MPC failures, 0 for other
        agents), and the per-step arrays of ``traces``
    """
    x_e, y_e, err = (record.infos[k] for k in TRACKING_KEYS)
    steps = record.length
    out: dict[str, Any] = {
        "episode": name,
        "return": record.episode_return,
        "steps": steps,
        "terminated": record.terminated,
        "inside_box": int(np.sum(inside_box(x_e, y_e))) / steps,
        "lateral_rmse": float(np.sqrt(_sequential_sum(y_e**2) / steps)),
        "tracking_rmse": float(np.sqrt(_sequential_sum(err**2) / steps)),
        "final_abs_y_e": abs(float(y_e[-1])),
        "failures": int(record.mpc_failures or 0),
    }
    out.update({k: record.infos[k].astype(float) for k in traces})
    return out


def evaluate(
    agent: Any,
    episodes: Sequence[EvalEpisode],
    reward: str = "dense",
    tau: float = 0.6,
    record: bool = False,
    wrap_env: EnvWrapper | None = None,
    **env_kwargs: Any,
) -> list[dict[str, Any]]:
    """:func:`episode_summary` of every episode; with ``record`` also the :data:`TRACE_KEYS` traces."""
    traces = TRACE_KEYS if record else ()
    keys = tuple(dict.fromkeys(TRACKING_KEYS + traces))
    return [episode_summary(drive(agent, e, reward, tau, keys, wrap_env, **env_kwargs), e.name, traces) for e in episodes]


YARDSTICK: dict[str, Any] = {"horizon": MpcSettings().horizon}
"""The MPC settings of the score's Naive and Expert: the classical controllers' defaults (``MpcSettings``' horizon
20), whatever horizon the learned policy plans with."""


def baseline_policy(mode: str, reward: str = "dense", tau: float = 0.6, **mpc_kwargs: Any) -> MpcPolicy:
    """An untrained ``MpcPolicy`` in a value-free mode (``naive`` or ``expert``), for the score's yardsticks, with the
    :data:`YARDSTICK` settings unless ``mpc_kwargs`` override them (``prediction_model`` replaces the env's)."""
    env = gym.make(ENV_IDS[reward], path="straight", turn_time_constant=tau)
    return DVMPC("MpcPolicy", env, policy_kwargs={"mode": mode, **YARDSTICK, **mpc_kwargs}).policy


def oracle_policy(mode: str, reward: str = "dense", tau: float = 0.6, **mpc_kwargs: Any) -> MpcPolicy:
    """:func:`baseline_policy` with the plant's true turning lag in its model (``LaggedUGVPredictionModel`` at
    ``tau``): the physical limit that a learned controller's model mismatch keeps it from, the "oracle"."""
    policy = baseline_policy(mode, reward, tau, prediction_model=LaggedUGVPredictionModel(), **mpc_kwargs)
    policy.set_model_parameters(np.array([tau]))
    return policy


def episode_scores(results: Sequence[dict], naive: Sequence[dict], expert: Sequence[dict]) -> np.ndarray:
    """Per-episode score ``(R - R_naive) / (R_expert - R_naive)`` (episodes in the same order in the three lists)."""
    r = np.array([x["return"] for x in results])
    rn = np.array([x["return"] for x in naive])
    re = np.array([x["return"] for x in expert])
    return (r - rn) / (re - rn)
