"""The cart-pole swing-up environment (gymnasium)."""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cartpole_envs.model import LAG_SUBSTEPS, CartPoleParams, action_to_force, energy, plant_step, speed_bounds
from cartpole_envs.rewards import REWARD_FUNCTIONS, REWARD_TYPES, WORST_REWARD, in_target
from cartpole_envs.symmetry import OBS_DIM
from robot_common.angles import wrap_angle

RENDER_MODES: tuple[str, ...] = ("rgb_array",)
"""Allowed values of the ``render_mode`` argument (or ``None``)."""
EPISODE_DURATION: float = 10.0
"""Default episode length in seconds."""


def _checked_number(name: str, value: Any, low: float, strict: bool) -> float:
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or (value <= low if strict else value < low):
        raise ValueError(f"{name}={value!r} must be a finite number {'>' if strict else '>='} {low:g}")
    return float(value)


def checked_action(action: Any) -> float:
    """The one normalised force command of ``action`` (shape ``(1,)``, ``(1, 1)`` or scalar) as a float, if it is
    finite; else ``ValueError`` (the cart-pole envs clip it to [-1, 1] themselves)."""
    a = np.asarray(action, dtype=float)
    if a.shape not in ((1,), (1, 1), ()):
        raise ValueError(f"action must have shape (1,), got {a.shape}")
    a = float(a.reshape(()))
    if not math.isfinite(a):
        raise ValueError(f"action {a} is not finite; actions must be finite numbers in [-1, 1]")
    return a


def _checked_tau(force_time_constant: Any, params: CartPoleParams) -> float:
    tau = _checked_number("force_time_constant", force_time_constant, 0.0, False)
    h = params.dt / (params.substeps * LAG_SUBSTEPS)
    # The plant's RK4 sub-steps resolve the lag only down to one sub-step; below that, use 0 (the ideal actuator).
    if 0.0 < tau < h:
        raise ValueError(f"force_time_constant={force_time_constant!r} must be 0 (ideal) or >= dt / {LAG_SUBSTEPS} = {h:g} s")
    return tau


def _check_choices(reward: str, render_mode: str | None) -> None:
    # Arguments taken from a fixed set: a wrong value is named together with the allowed ones.
    if reward not in REWARD_TYPES:
        raise ValueError(f"unknown reward {reward!r}; allowed: {', '.join(REWARD_TYPES)}")
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None, {', '.join(RENDER_MODES)}")


class CartPoleSwingUpEnv(gym.Env):
    """
    ## Description

    The classic cart-pole (Barto, Sutton & Anderson 1983; the equations of Florian 2007, as in gymnasium's
    `CartPole`): a 1 kg cart on a frictionless rail of half-length 2.4 m carries a uniform 0.1 kg pole of half-length
    0.5 m on a frictionless hinge. The pole starts hanging down; the task is to swing it up by pushing the cart with a
    continuous force of at most 10 N, and to balance it upright over the rail's centre. One push cannot swing it up:
    the controller has to pump, and turn the cart before it reaches the rail's ends.

    The plant (`cartpole_envs.model.plant_step`) integrates the dynamics with one classical RK4 step per period
    `dt = 0.05 s`, the same discretisation as the MPC's prediction model, when its actuator is ideal. Otherwise its
    actuator force follows the command through the first-order lag `dF/dt = (F_cmd - F) / tau`,
    `tau = force_time_constant`, solved exactly, and the plant takes 10 RK4 sub-steps per period, so that they resolve
    the lag. `tau = 0` (the default) is the ideal actuator: the plant then is the nominal model exactly. The lag is the
    model mismatch: the nominal model that an MPC uses (`cartpole_envs.model.cartpole_ode`) applies the command at
    once.

    ## Action Space

    `Box(-1, 1, (1,), float32)`: the normalised force command, `F_cmd = force_max * action` (N), held for one period.
    Finite actions outside `[-1, 1]` are clipped; a non-finite action raises `ValueError`.

    ## Observation Space

    `Box(low, high, (7,), float32)`; `theta = 0` is upright, positive `theta` leans the pole's top toward `+x`.

    | Num | Observation                                 | Min          | Max         | Unit  |
    |-----|---------------------------------------------|--------------|-------------|-------|
    | 0   | `x`, cart position (0: the rail's centre)   | `-X`         | `X`         | m     |
    | 1   | `cos theta`                                 | -1           | 1           |       |
    | 2   | `sin theta`                                 | -1           | 1           |       |
    | 3   | `x_dot`, cart velocity                      | `-V`         | `V`         | m/s   |
    | 4   | `theta_dot`, pole angular velocity          | `-W`         | `W`         | rad/s |
    | 5   | `F`, the actuator's force (lagged)          | `-force_max` | `force_max` | N     |
    | 6   | `F_cmd`, the last force command             | `-force_max` | `force_max` | N     |

    The angle enters as `(cos theta, sin theta)`, which is continuous where a wrapped angle jumps (at the hanging
    start). `F` is the plant's hidden lag state (with `tau = 0` it equals `F_cmd`); it makes the observation the
    plant's whole state. `V` and `W` bound the speeds of any run of `episode_duration` from the random starts
    (`cartpole_envs.model.speed_bounds`: the force's work bounds the energy; a `state` given to `reset` may exceed
    them), `X = x_max + V dt` the position after the step that leaves the rail (1% margins).

    ## Rewards

    Evaluated at the state reached by the step (`cartpole_envs.rewards`):

    * `reward="dense"`: *r = -(0.7 (1 - cos theta) / 2 + 0.1 (x / 2.4)<sup>2</sup> + 0.1 x_dot<sup>2</sup> /
      (x_dot<sup>2</sup> + 1) + 0.1 theta_dot<sup>2</sup> / (theta_dot<sup>2</sup> + 16))*, in `(-1, 0]` on the rail
    * `reward="sparse"`: *r = 0* while *cos theta > 0.95* and *|x| < 0.25*, else *-1*

    **Leaving the rail.** So that terminating never pays better than staying on the rail, the terminal step adds the
    worst on-rail per-step reward, -1, for every step the episode had left (`info["termination_penalty"]`).

    ## Starting State

    The pole hangs down: `theta = pi + d_theta`, with `x`, `x_dot`, `d_theta`, `theta_dot` uniform in
    `[-init_noise, init_noise]` (m, m/s, rad, rad/s; 0.05 by default), drawn from `np_random`. The actuator's force and
    the last command start at 0. `reset(options={"state": [x, x_dot, theta, theta_dot]})` starts from the given state
    (for tests and evaluation), which must be finite and on the rail.

    ## Episode End

    * Termination: the cart leaves the rail, `|x| > x_max = 2.4` m.
    * Truncation: after `episode_duration` (10 s: 200 steps). No `TimeLimit` wrapper is needed.

    ## Info

    `theta` (rad, wrapped to `(-pi, pi]`), `upright` (the sparse reward's target: `cos theta > 0.95` and `|x| < 0.25`),
    `energy` (J, `cartpole_envs.model.energy`), `state` (`(4,)`, the plant's `[x, x_dot, theta, theta_dot]`, `theta`
    unwrapped), `force` (N, the actuator's), `time` (s), `termination_penalty` (the added amount, 0 unless terminated).

    ## Arguments

    | Argument | Default | Allowed | Meaning |
    |---|---|---|---|
    | `reward` | `"dense"` (`SwingUp-v0`), `"sparse"` (`SwingUpSparse-v0`) | `"dense"`, `"sparse"` | the reward |
    | `force_time_constant` | `0.0` | `0` or `>= dt / 10` s | the actuator lag `tau` of the plant (0: ideal, no mismatch) |
    | `dt` | `0.05` | `> 0` s | control period |
    | `force_max` | `10.0` | `> 0` N | force limit |
    | `episode_duration` | `10.0` | `>= dt` s | truncation time |
    | `init_noise` | `0.05` | `[0, 0.5]` | half-width of the start's perturbation |
    | `render_mode` | `None` | `None`, `"rgb_array"` | `(400, 600, 3)` frames of the rail, cart and pole |
    | `model_force_lag` | `False` | `bool` | `prediction_model()` carries the actuator lag, its `tau` identified online |

    Unknown or invalid values raise `ValueError` naming the allowed ones.

    ```python
    >>> import gymnasium as gym
    >>> env = gym.make("cartpole_envs:CartPole/SwingUp-v0", force_time_constant=0.1)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (7,)

    ```

    `prediction_model()` returns the MPC's view of this robot (`cartpole_envs.prediction.CartPolePredictionModel`).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 20}

    def __init__(
        self,
        reward: str = "dense",
        force_time_constant: float = 0.0,
        dt: float = 0.05,
        force_max: float = 10.0,
        episode_duration: float = EPISODE_DURATION,
        init_noise: float = 0.05,
        render_mode: str | None = None,
        model_force_lag: bool = False,
    ) -> None:
        _check_choices(reward, render_mode)
        if not isinstance(model_force_lag, (bool, np.bool_)):
            raise ValueError(f"model_force_lag={model_force_lag!r} must be a bool")
        self.model_force_lag = bool(model_force_lag)
        dt, force_max = _checked_number("dt", dt, 0.0, True), _checked_number("force_max", force_max, 0.0, True)
        self.params = CartPoleParams(dt=dt, force_max=force_max)
        self.tau = _checked_tau(force_time_constant, self.params)
        self.force_time_constant = self.tau
        self.episode_duration = _checked_number("episode_duration", episode_duration, self.params.dt, False)
        self.init_noise = _checked_number("init_noise", init_noise, 0.0, False)
        if self.init_noise > 0.5:
            raise ValueError(f"init_noise={init_noise!r} must be in [0, 0.5] (the start must hang near the bottom)")
        self.reward_type = reward
        self.render_mode = render_mode
        self.n_steps = int(np.floor(self.episode_duration / self.params.dt + 1e-9))
        """Steps of a full episode; it is truncated after them."""
        self.observation_space = self._observation_space()
        self.action_space = spaces.Box(low=-1.0, high=1.0, shape=(1,), dtype=np.float32)

        # Plant state, the actuator's force and the last command.
        self._s = np.array([0.0, 0.0, np.pi, 0.0])
        self._force = 0.0
        self._cmd = 0.0
        self._k = 0
        self._started = False
        self._renderer: Any = None

    def _observation_space(self) -> spaces.Box:
        # Provable bounds (see the class docstring), each with a 1% margin.
        p, n = self.params, self.init_noise
        m_l = p.pole_mass * p.pole_half_length
        # Upper bound of the energy of every start (|cos| <= 1 in the cross term; the height near the bottom).
        e_start = (0.5 * p.total_mass * n**2 + m_l * n * n + (2.0 / 3.0) * m_l * p.pole_half_length * n**2
                   + p.gravity * m_l * (1.0 - math.cos(n)))  # fmt: skip
        v_max, w_max = (1.01 * b for b in speed_bounds(p, e_start, self.n_steps * p.dt))
        x_max = 1.01 * (p.x_max + v_max * p.dt)
        high = np.array([x_max, 1.0, 1.0, v_max, w_max, p.force_max, p.force_max], dtype=np.float32)
        assert high.shape == (OBS_DIM,)
        return spaces.Box(low=-high, high=high, dtype=np.float32)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode with the pole hanging down; see the class docstring for the start states."""
        super().reset(seed=seed)
        options = dict(options or {})
        state = options.pop("state", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; allowed: state")
        if state is not None:
            self._s = self._check_state(state)
        else:
            d = self.np_random.uniform(-self.init_noise, self.init_noise, size=4)
            self._s = np.array([d[0], d[1], np.pi + d[2], d[3]])
        self._force, self._cmd, self._k, self._started = 0.0, 0.0, 0, True
        return self._observe(), self._info(0.0)

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply one force command for ``dt``; see the class docstring for the reward and the episode end."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = checked_action(action)
        p = self.params
        cmd = float(np.clip(action_to_force(min(max(a, -1.0), 1.0), p), -p.force_max, p.force_max))
        self._s, force = plant_step(self._s, self._force, cmd, p, self.tau)
        # The lag stays between its start and the command; the clip only guards round-off.
        self._force = float(np.clip(force, -p.force_max, p.force_max))
        self._cmd = cmd
        self._k += 1
        x, theta = float(self._s[0]), float(self._s[2])
        reward = float(REWARD_FUNCTIONS[self.reward_type](x, math.cos(theta), math.sin(theta), self._s[1], self._s[3]))
        terminated = abs(x) > p.x_max
        truncated = self._k >= self.n_steps
        penalty = WORST_REWARD * max(self.n_steps - self._k, 0) if terminated else 0.0
        return self._observe(), reward + penalty, terminated, truncated, self._info(penalty)

    def render(self) -> np.ndarray | None:
        """An ``(400, 600, 3)`` uint8 frame if ``render_mode="rgb_array"``, else None."""
        if self.render_mode != "rgb_array":
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        from cartpole_envs.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer()
        p = self.params
        return self._renderer.draw(self._s.copy(), p.x_max, 2 * p.pole_half_length, self._cmd / p.force_max,
                                   title=f"t = {self._k * p.dt:.2f} s")  # fmt: skip

    def close(self) -> None:
        """Release the renderer (calling it twice is fine)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ project API
    def prediction_model(self) -> Any:
        """The MPC's view of this robot: ``CartPolePredictionModel(params, reward)``, or its lagged form with
        ``model_force_lag`` (picklable)."""
        from cartpole_envs.prediction import CartPolePredictionModel, LaggedCartPolePredictionModel

        cls = LaggedCartPolePredictionModel if self.model_force_lag else CartPolePredictionModel
        return cls(params=self.params, reward=self.reward_type)

    @property
    def plant_state(self) -> np.ndarray:
        """A copy of the plant state ``[x, x_dot, theta, theta_dot]`` (``theta`` unwrapped)."""
        return self._s.copy()

    @property
    def actuator_force(self) -> float:
        """The actuator's force in N (the lag's state)."""
        return self._force

    @property
    def last_command(self) -> float:
        """The last force command in N."""
        return self._cmd

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # matplotlib figures are rebuilt on demand
        return state

    # ------------------------------------------------------------------ helpers
    def _check_state(self, state: Any) -> np.ndarray:
        s = np.array(state, dtype=float)
        if s.shape != (4,) or not np.all(np.isfinite(s)):
            raise ValueError(f"state={state!r} must be 4 finite numbers [x, x_dot, theta, theta_dot]")
        if abs(s[0]) > self.params.x_max:
            raise ValueError(f"state x={s[0]} is off the rail (|x| <= {self.params.x_max})")
        return s

    def _observe(self) -> np.ndarray:
        s = self._s
        return np.array([s[0], math.cos(s[2]), math.sin(s[2]), s[1], s[3], self._force, self._cmd], dtype=np.float32)

    def _info(self, penalty: float) -> dict[str, Any]:
        s = self._s
        theta = wrap_angle(float(s[2]))
        return {
            "theta": theta,
            "upright": bool(in_target(float(s[0]), math.cos(s[2]))),
            "energy": float(energy(s, self.params)),
            "state": s.copy(),
            "force": self._force,
            "time": self._k * self.params.dt,
            "termination_penalty": float(penalty),
        }
