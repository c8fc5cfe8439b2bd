"""DeepMind Control's cart-pole swing-up (``dm_control.suite``, MuJoCo) as a gymnasium environment."""

from __future__ import annotations

import math
import os
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cartpole_envs.model import speed_bounds
from cartpole_envs.swingup_env import checked_action
from dmc_envs.model import EPISODE_STEPS, GEAR, RAIL, TIMESTEP, dmc_cartpole_params
from dmc_envs.rewards import in_target

TASKS: dict[str, str] = {"swingup": "dense", "swingup_sparse": "sparse"}
"""The DMC tasks this env wraps and the reward type of each."""
START_SPREAD: float = 0.05
"""Five standard deviations of DMC's start noise (0.01 in position, angle and both speeds): the observation bounds
cover starts up to this far from the hanging rest."""
RAIL_STOP_TIME: float = 0.1
"""Seconds within which the soft rail limit (a critically damped constraint, time constant 0.08 s) stops the cart:
the observation's ``x`` bound adds the top speed times this to the rail."""


def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name}={value!r} must be an int >= {low}")
    return int(value)


def _check_args(task: str, action_repeat: Any, reward_offset: Any, episode_steps: Any) -> tuple[int, float, int]:
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; allowed: {', '.join(TASKS)}")
    repeat, steps = _check_int("action_repeat", action_repeat, 1), _check_int("episode_steps", episode_steps, 1)
    if steps % repeat:
        raise ValueError(f"episode_steps={steps} must be a multiple of action_repeat={repeat}")
    ok = isinstance(reward_offset, (int, float, np.floating)) and not isinstance(reward_offset, bool)
    if not (ok and math.isfinite(reward_offset)):
        raise ValueError(f"reward_offset={reward_offset!r} must be a finite number")
    return repeat, float(reward_offset), steps


def _load(task: str) -> Any:
    # No rendering: without MUJOCO_GL, dm_control probes GLFW at import and warns on a headless machine.
    os.environ.setdefault("MUJOCO_GL", "disable")
    from dm_control import suite

    # The task's random is reseeded at every reset; our own counter ends the episode (no DMC time limit).
    return suite.load("cartpole", task, task_kwargs={"random": 0, "time_limit": float("inf")})


class DMCCartPoleEnv(gym.Env):
    """
    ## Description

    DeepMind Control's cart-pole (Tassa et al. 2018, `dm_control.suite.load("cartpole", task)`), simulated by MuJoCo:
    a 1 kg cart on a rail of ±1.8 m with soft limits carries a 0.1 kg capsule pole (1 m, radius 0.045 m) on a hinge;
    both joints are slightly damped. The pole starts hanging down; a motor of gear 10 pushes the cart with at most
    10 N. The task is DMC's `swingup` (smooth reward) or `swingup_sparse`.

    One env step holds the action for `action_repeat` DMC steps of 0.01 s (default 5: 0.05 s, the package's cart-pole
    period). Returns are counted as DMC counts them: an episode is 1000 DMC steps, its DMC return at most 1000.

    ## Action Space

    `Box(-1, 1, (1,), float32)`: DMC's control, the force over the gear (`F = 10 a` N), held for the env step. Finite
    actions outside `[-1, 1]` are clipped; a non-finite action raises `ValueError`.

    ## Observation Space

    `Box(low, high, (7,), float32)`, the layout of the package's cart-pole (`cartpole_envs`), so that its prediction
    model reads it. `theta = 0` is upright, positive `theta` leans the pole's top toward `+x`. Entries 0-4 are DMC's own
    observation (`position` = `[x, cos, sin]`, `velocity`).

    | Num | Observation                                  | Min   | Max  | Unit  |
    |-----|----------------------------------------------|-------|------|-------|
    | 0   | `x`, cart position (0: the rail's centre)    | `-X`  | `X`  | m     |
    | 1   | `cos theta`                                  | -1    | 1    |       |
    | 2   | `sin theta`                                  | -1    | 1    |       |
    | 3   | `x_dot`, cart velocity                       | `-V`  | `V`  | m/s   |
    | 4   | `theta_dot`, pole angular velocity           | `-W`  | `W`  | rad/s |
    | 5   | `F`, the motor's force (the last action)     | -10   | 10   | N     |
    | 6   | `F_cmd`, the last force command              | -10   | 10   | N     |

    MuJoCo's motor has no lag, so `F = F_cmd = 10 a` of the last step (0 after a reset). `V` and `W` bound the speeds
    of an episode of 10 s by the work of the force (`cartpole_envs.model.speed_bounds`; damping only removes energy);
    `X = 1.8 + 0.1 s * V` adds the soft limit's stop to the rail. Margins of 1%.

    ## Rewards

    DMC's reward (`dmc_envs.rewards`), evaluated after each DMC step and summed over the env step:

    * `swingup`: *(1 + cos theta) / 2 · (5 - a²) / 5 · (1 + 0.1^((theta_dot / 5)²)) / 2 · (1 + 0.1^((x / 2)²)) / 2*
    * `swingup_sparse`: *1* while *cos theta ≥ 0.995* and *|x| ≤ 0.25*, else *0*

    The env's reward adds `reward_offset` per DMC step: with the default `-1`, it is DMC's summed reward minus
    `action_repeat`, in `[-action_repeat, 0]`, as DVMPC's default non-positive value output assumes. A full episode's
    DMC return is its return plus 1000 (there is no termination); `info["dmc_return"]` reports it directly.
    `reward_offset=0` gives DMC's reward as it is.

    ## Starting State

    DMC's: `x` and `theta - pi` normal with standard deviation 0.01 (m, rad), both speeds likewise (m/s, rad/s), drawn
    by DMC's task random, which every `reset` reseeds from the env's `np_random`: `reset(seed=s)` fixes the episode.

    ## Episode End

    * Termination: none (the rail's limits are soft; the cart cannot leave).
    * Truncation: after `episode_steps` DMC steps (1000, 10 s: 200 env steps at the default repeat).

    ## Info

    `dmc_reward` (DMC's reward summed over the step, 0 at a reset), `dmc_return` (its sum over the episode so far),
    `upright` (in the sparse target), `theta` (rad, wrapped to `(-pi, pi]`), `state` (`(4,)`, MuJoCo's
    `[x, x_dot, theta, theta_dot]`, `theta` unwrapped), `time` (s).

    ## Arguments

    | Argument | Default | Allowed | Meaning |
    |---|---|---|---|
    | `task` | `"swingup"` (`CartPoleSwingUp-v0`), `"swingup_sparse"` (`CartPoleSwingUpSparse-v0`) | these two | the DMC task |
    | `action_repeat` | `5` | int `>= 1` | DMC steps per env step |
    | `reward_offset` | `-1.0` | finite | added to DMC's reward per DMC step |
    | `episode_steps` | `1000` | a multiple of `action_repeat` | DMC steps per episode |
    | `value_energy` | `False` | `True`, `False` | the pole's energy error in the MPC's value input (`prediction_model()`) |

    Invalid values raise `ValueError` naming the allowed ones. Rendering is not offered: the env sets `MUJOCO_GL`
    to `disable` unless it is set already.

    ```python
    >>> import gymnasium as gym
    >>> env = gym.make("dmc_envs:DMC/CartPoleSwingUpSparse-v0")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (7,)

    ```

    `prediction_model()` returns the MPC's view of this robot (`dmc_envs.prediction.DMCCartPolePredictionModel`).
    """

    metadata = {"render_modes": [], "render_fps": 20}

    def __init__(self, task: str = "swingup", action_repeat: int = 5, reward_offset: float = -1.0,
                 episode_steps: int = EPISODE_STEPS, value_energy: bool = False) -> None:  # fmt: skip
        self.action_repeat, self.reward_offset, self.episode_steps = _check_args(task, action_repeat, reward_offset,
                                                                                 episode_steps)  # fmt: skip
        if not isinstance(value_energy, bool):
            raise ValueError(f"value_energy={value_energy!r} must be True or False")
        self.task, self.value_energy = task, value_energy
        self.reward_type = TASKS[task]
        self.params = dmc_cartpole_params(self.action_repeat)
        self.n_steps = self.episode_steps // self.action_repeat
        """Env steps of a full episode; it is truncated after them."""
        self.observation_space = self._observation_space()
        self.action_space = spaces.Box(low=-1.0, high=1.0, shape=(1,), dtype=np.float32)
        self._dmc = _load(task)
        self._force, self._k, self._dmc_return, self._started = 0.0, 0, 0.0, False

    def _observation_space(self) -> spaces.Box:
        p, n = self.params, START_SPREAD
        m_l = p.pole_mass * p.pole_half_length
        e_start = (0.5 * p.total_mass * n**2 + m_l * n * n + (2.0 / 3.0) * m_l * p.pole_half_length * n**2
                   + p.gravity * m_l * (1.0 - math.cos(n)))  # fmt: skip
        v_max, w_max = (1.01 * b for b in speed_bounds(p, e_start, self.episode_steps * TIMESTEP))
        x_max = 1.01 * (RAIL + RAIL_STOP_TIME * v_max)
        high = np.array([x_max, 1.0, 1.0, v_max, w_max, GEAR, GEAR], dtype=np.float32)
        return spaces.Box(low=-high, high=high, dtype=np.float32)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a DMC episode, its task random reseeded from ``np_random``; no options are accepted."""
        super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; allowed: none")
        self._dmc.task.random.seed(int(self.np_random.integers(2**32)))
        timestep = self._dmc.reset()
        self._force, self._k, self._dmc_return, self._started = 0.0, 0, 0.0, True
        return self._observe(timestep.observation), self._info(0.0)

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Hold the action for ``action_repeat`` DMC steps; the reward is DMC's summed, plus the offsets."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = checked_action(action)
        control = np.array([min(max(a, -1.0), 1.0)])
        dmc_reward = 0.0
        for _ in range(self.action_repeat):
            timestep = self._dmc.step(control)
            dmc_reward += float(timestep.reward)
        self._force, self._k = GEAR * float(control[0]), self._k + 1
        self._dmc_return += dmc_reward
        reward = dmc_reward + self.reward_offset * self.action_repeat
        return self._observe(timestep.observation), reward, False, self._k >= self.n_steps, self._info(dmc_reward)

    # ------------------------------------------------------------------ project API
    def prediction_model(self) -> Any:
        """The MPC's view of this robot: ``DMCCartPolePredictionModel(reward, action_repeat, reward_offset,
        value_energy)``."""
        from dmc_envs.prediction import DMCCartPolePredictionModel

        return DMCCartPolePredictionModel(self.reward_type, self.action_repeat, self.reward_offset, self.value_energy)

    @property
    def dmc(self) -> Any:
        """The wrapped ``dm_control`` environment (its ``physics`` and ``task``), for tests and diagnostics."""
        return self._dmc

    @property
    def plant_state(self) -> np.ndarray:
        """MuJoCo's ``[x, x_dot, theta, theta_dot]`` (``theta`` unwrapped)."""
        data = self._dmc.physics.data
        return np.array([data.qpos[0], data.qvel[0], data.qpos[1], data.qvel[1]], dtype=float)

    # ------------------------------------------------------------------ helpers
    def _observe(self, observation: Any) -> np.ndarray:
        x, cos, sin = observation["position"]
        x_dot, theta_dot = observation["velocity"]
        return np.array([x, cos, sin, x_dot, theta_dot, self._force, self._force], dtype=np.float32)

    def _info(self, dmc_reward: float) -> dict[str, Any]:
        s = self.plant_state
        return {
            "dmc_reward": dmc_reward,
            "dmc_return": self._dmc_return,
            "upright": bool(in_target(s[0], math.cos(s[2]))),
            "theta": math.atan2(math.sin(s[2]), math.cos(s[2])),
            "state": s,
            "time": self._k * self.action_repeat * TIMESTEP,
        }
