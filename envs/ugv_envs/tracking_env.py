"""The UGV path-tracking environment (gymnasium), after Karnchanachari et al., L4DC 2020, Section 4.1."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ugv_envs.frenet import PREVIEW_START, frenet_error, obs_dim, pose_from_error, preview
from ugv_envs.model import UnicycleParams, action_to_command, control_point, plant_step
from ugv_envs.paths import KAPPA_BOUND, NAMED_DURATION, PATH_NAMES, V_REF, ReferencePath, make_path
from ugv_envs.rewards import REWARD_FUNCTIONS, REWARD_TYPES, SPARSE_BOX, worst_on_track_reward

START_MODES: tuple[str, ...] = ("spread", "fixed")
"""Allowed values of the ``start`` argument (or ``None``: spread on ``random``, fixed on the named paths)."""
STRAIGHT_START_OFFSET: float = 0.5
"""Lateral start offset in m (to the left) on the ``straight`` path, as in the paper."""
PLANT_SUBSTEPS: int = 10
"""RK4 sub-steps of the plant per control period."""
RENDER_MODES: tuple[str, ...] = ("rgb_array",)
"""Allowed values of the ``render_mode`` argument (or ``None``)."""


def _check_choices(path: Any, reward: str, start: str | None, render_mode: str | None) -> None:
    # Arguments taken from a fixed set: a wrong value is named together with the allowed ones.
    if reward not in REWARD_TYPES:
        raise ValueError(f"unknown reward {reward!r}; allowed: {', '.join(REWARD_TYPES)}")
    if start is not None and start not in START_MODES:
        raise ValueError(f"unknown start {start!r}; allowed: None, {', '.join(START_MODES)}")
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None, {', '.join(RENDER_MODES)}")
    if isinstance(path, str) and path not in PATH_NAMES:
        raise ValueError(f"unknown path {path!r}; allowed: {', '.join(PATH_NAMES)} (or a ReferencePath)")
    if not isinstance(path, (str, ReferencePath)):
        raise ValueError(f"path={path!r} must be one of {', '.join(PATH_NAMES)} or a ReferencePath")


def _checked_params(preview_steps: Any, dt: Any) -> UnicycleParams:
    if isinstance(preview_steps, bool) or not isinstance(preview_steps, (int, np.integer)) or preview_steps < 1:
        raise ValueError(f"preview_steps={preview_steps!r} must be an integer >= 1")
    if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt={dt!r} must be a finite number > 0 (seconds)")
    return UnicycleParams(dt=float(dt))


def _checked_tau(turn_time_constant: float, dt: float) -> float:
    tau = float(turn_time_constant)
    h = dt / PLANT_SUBSTEPS
    # RK4 on the lag is stable and overshoot-free for h / tau <= 1; below that, use tau = 0 (ideal response).
    if not (np.isfinite(tau) and (tau == 0.0 or tau >= h)):
        raise ValueError(f"turn_time_constant={turn_time_constant!r} must be 0 (ideal) or >= dt / {PLANT_SUBSTEPS} = {h:g} s")
    return tau


def _checked_max_track_error(max_track_error: float) -> float:
    # Above the box's corner distance, so that every state the sparse reward pays 0 for is on the track.
    value = float(max_track_error)
    if not (np.isfinite(value) and value > SPARSE_BOX * np.sqrt(2.0)):
        raise ValueError(f"max_track_error={max_track_error!r} must be finite and > {SPARSE_BOX * np.sqrt(2.0):.4f} m")
    return value


def _as_range(name: str, value: float | Sequence[float]) -> tuple[float, float]:
    if np.ndim(value) == 0:
        half = float(value)  # type: ignore[arg-type]
        lo, hi = -half, half
    else:
        vals = [float(v) for v in value]  # type: ignore[union-attr]
        if len(vals) != 2:
            raise ValueError(f"{name}={value!r} must be a half-width >= 0 or a (low, high) pair")
        lo, hi = vals
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
        raise ValueError(f"{name}={value!r} must be a finite half-width >= 0 or a (low, high) pair with low <= high")
    return lo, hi


class UGVPathTrackingEnv(gym.Env):
    """
    ## Description

    A differential-drive UGV tracks a time-parameterised reference trajectory with its control point P, a distance
    `l = 0.2 m` ahead of the axle centre (Karnchanachari et al., "Practical Reinforcement Learning For MPC", L4DC
    2020, Section 4.1 and Appendices B-D). The reference pose moves along the path at `v_ref = 0.5 m/s`.

    The robot takes velocity commands, as the paper's robot does. The simulated plant (`ugv_envs.model.plant_step`,
    10 RK4 sub-steps per period `dt`) ramps the linear velocity to the command at most at `a_max = 1 m/s^2`, and
    its turning rate follows the ramped turning command (at most `alpha_max = 3 rad/s^2`) through the first-order lag
    `d omega/dt = (omega_cmd - omega) / tau`, `tau = turn_time_constant` (0.6 s by default, the paper's training value;
    `tau = 0` is an ideal turn response). The lag is the model mismatch: the nominal unicycle that an MPC uses
    (`ugv_envs.model.unicycle_ode`) does not have it.

    ## Action Space

    `Box(-1, 1, (2,), float32)`: normalised velocity commands, mapped by `ugv_envs.model.action_to_command`.
    Finite actions outside `[-1, 1]` are clipped; a non-finite action raises `ValueError`.

    | Num | Action                             | Min  | Max | Physical command             | Unit  |
    |-----|------------------------------------|------|-----|------------------------------|-------|
    | 0   | linear velocity command (affine)   | -1   | 1   | `v_cmd` in `[-0.5, 1.0]`     | m/s   |
    | 1   | turning-rate command               | -1   | 1   | `omega_cmd` in `[-1.5, 1.5]` | rad/s |

    ## Observation Space

    `Box(low, high, (7 + 3 P,), float32)`, `P = preview_steps`. The layout constants are in `ugv_envs.frenet`.
    Error coordinates (paper Appendix "Error Coordinates"): `x_e` is P's error along the reference heading (positive:
    ahead of the reference pose), `y_e` to the reference's left (a robot 0.3 m left of the path has `y_e = +0.3`),
    `psi_e = wrap(psi - psi_ref)`. `E = max_track_error + (max(|v_min|, v_max) + l omega_max + v_ref) dt` (plus 1%) bounds
    the position errors: they are at most `max_track_error` before the last step, which moves P by at most
    `(|v| + l |omega|) dt` and the reference by `v_ref dt`.

    | Num        | Observation                                                    | Min           | Max          | Unit  |
    |------------|----------------------------------------------------------------|---------------|--------------|-------|
    | 0          | `x_e`, error of P along the reference heading                  | -E            | E            | m     |
    | 1          | `y_e`, error of P to the left of the reference                 | -E            | E            | m     |
    | 2          | `psi_e`, heading error, wrapped to (-pi, pi]                   | -pi           | pi           | rad   |
    | 3          | `v`, measured linear velocity                                  | -0.5          | 1.0          | m/s   |
    | 4          | `omega`, measured turning rate                                 | -1.5          | 1.5          | rad/s |
    | 5          | `v_cmd`, last linear velocity command                          | -0.5          | 1.0          | m/s   |
    | 6          | `omega_cmd`, last turning-rate command                         | -1.5          | 1.5          | rad/s |
    | 7 + 3(j-1) | `dx_j`: reference x at `t + j dt`, current reference frame     | `-v_ref P dt` | `v_ref P dt` | m     |
    | 8 + 3(j-1) | `dy_j`: reference y at `t + j dt`, same frame                  | `-v_ref P dt` | `v_ref P dt` | m     |
    | 9 + 3(j-1) | `dpsi_j = psi_ref(t + j dt) - psi_ref(t)`, unwrapped           | `-2 v_ref P dt` | `2 v_ref P dt` | rad |

    The current reference frame has its origin at the reference pose at time `t` and its x axis along `psi_ref(t)`.
    The preview bounds hold because the reference travels `v_ref j dt` metres of path in `j` steps and every path's
    curvature is at most `KAPPA_BOUND = 2` 1/m (the preview bounds carry a 1% margin). `v`, `omega` are the measured
    (lagged) body velocities, `v_cmd`, `omega_cmd` the robot's inputs; at reset the last command equals the start
    velocities.

    ## Rewards

    Paper Appendix B, evaluated at the state reached by the step (reference time `t + dt`):

    * `reward="dense"`: *r = -(x_e<sup>2</sup> + y_e<sup>2</sup>)*
    * `reward="sparse"`: *r = -0.5* if *|x_e| > 0.1* or *|y_e| > 0.1*, else *0*

    **Leaving the track.** The episode terminates when *sqrt(x_e<sup>2</sup> + y_e<sup>2</sup>) > max_track_error*.
    So that terminating never pays better than staying on the track, the terminal step adds the worst on-track
    per-step reward for every step the episode had left: `-max_track_error**2` (dense) or `-0.5` (sparse) per
    remaining step, paid at once (`info["termination_penalty"]`). Any continuation that stays on the track earns at
    least that much per step, so the terminal return is at most the return of staying, with or without discounting.

    ## Starting State

    The start is given in error coordinates `(x_e, y_e, psi_e, v, omega)` of the control point (the axle is placed
    `l` behind P along the heading); the last command is set to `(v, omega)`.

    * `start="spread"` (the default on `path="random"`, for training): uniform in `x_e` in `init_along` (+-0.5 m:
      ahead of and behind the reference), `y_e` in `init_lateral` (+-0.5 m: both sides), `psi_e` in `init_heading`
      (+-0.5 rad), `v` in `init_v` ([0, 0.8] m/s) and `omega` in `init_omega` (+-0.5 rad/s).
    * `start="fixed"` (the default on the named paths, the paper's evaluation starts): at rest, P on the reference
      heading along it; on `path="straight"`, P is 0.5 m to the left of the path (`y_e = +0.5`).
    * `reset(options={"start_error": [x_e, y_e, psi_e, v, omega]})` starts from the given error state (for tests and
      evaluation); velocities must be inside the limits and the position error on the track.

    ## Episode End

    * Termination: leaving the track (above).
    * Truncation: at the end of the reference, after `int(duration / dt)` steps: 25 s (250 steps at `dt = 0.1`) on
      `random` (`episode_duration`), `straight`, `curves` and `tight_turn`, 26.2 s (262 steps) on `figure_eight`
      (one lap). No `TimeLimit` wrapper is needed; the path extends past its end by at least the preview.

    ## Info

    `tracking_error` (m, the norm of `(x_e, y_e)`), `x_e`, `y_e`, `psi_e`, `progress` (m: arc length of the
    projection of P onto the path, what the paper plots against; searched near the reference, negative before the
    start), `reference_progress` (m: `v_ref t`, where the reference pose is), `reference_pose` (`(3,)` map frame),
    `pose` (`(3,)` axle pose, map frame), `time` (s), `termination_penalty` (the added amount, 0 unless terminated).

    ## Arguments

    | Argument | Default | Allowed | Meaning |
    |---|---|---|---|
    | `path` | `"random"` | `random`, `straight`, `curves`, `tight_turn`, `figure_eight`, a `ReferencePath` | reference |
    | `reward` | `"dense"` (`-v0`), `"sparse"` (`Sparse-v0`) | `"dense"`, `"sparse"` | reward of Appendix B |
    | `turn_time_constant` | `0.6` | `0` or `>= dt / 10` s | turning lag `tau` of the plant |
    | `preview_steps` | `20` | int `>= 1` | number `P` of previewed reference poses |
    | `dt` | `0.1` | `> 0` s | control period (`UnicycleParams(dt=dt)`) |
    | `episode_duration` | `None` | `None`, `>= dt` s | `random`: 25 s if None; named: at most (None: all) the path's |
    | `max_track_error` | `1.5` | m, `> 0.1 sqrt 2` and > every start error | termination distance of P |
    | `start` | `None` | `None`, `"spread"`, `"fixed"` | start states (None: spread on `random`, else fixed) |
    | `init_along`, `init_lateral` | `0.5`, `0.5` | half-width or `(low, high)` | spread of `x_e`, `y_e` (m) |
    | `init_heading` | `0.5` | the same, inside `[-pi, pi]` | spread of `psi_e` (rad) |
    | `init_v`, `init_omega` | `(0.0, 0.8)`, `0.5` | the same, inside the limits | spread of `v` (m/s), `omega` (rad/s) |
    | `render_mode` | `None` | `None`, `"rgb_array"` | `(480, 480, 3)` frames of path, robot and preview |
    | `model_turn_lag` | `False` | `bool` | the prediction model carries the turning lag, its `tau` identified online |

    A `random` path is drawn anew from `np_random` at every reset. Unknown values raise `ValueError` naming the
    allowed ones.

    ```python
    >>> import gymnasium as gym
    >>> env = gym.make("ugv_envs:UGV/PathTracking-v0", path="curves", turn_time_constant=0.6)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (67,)

    ```

    `prediction_model()` returns the MPC's view of this robot: `ugv_envs.prediction.UGVPredictionModel`, the nominal
    unicycle, or with `model_turn_lag=True` `ugv_envs.prediction.LaggedUGVPredictionModel`, which declares the lag's
    time constant (prior 0, the nominal model) for DVMPC to identify from its replay. The plant is the same either way.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(
        self,
        path: str | ReferencePath = "random",
        reward: str = "dense",
        turn_time_constant: float = 0.6,
        preview_steps: int = 20,
        dt: float = 0.1,
        episode_duration: float | None = None,
        max_track_error: float = 1.5,
        start: str | None = None,
        init_along: float | Sequence[float] = 0.5,
        init_lateral: float | Sequence[float] = 0.5,
        init_heading: float | Sequence[float] = 0.5,
        init_v: float | Sequence[float] = (0.0, 0.8),
        init_omega: float | Sequence[float] = 0.5,
        render_mode: str | None = None,
        model_turn_lag: bool = False,
    ) -> None:
        _check_choices(path, reward, start, render_mode)
        if not isinstance(model_turn_lag, (bool, np.bool_)):
            raise ValueError(f"model_turn_lag={model_turn_lag!r} must be a bool")
        self.model_turn_lag = bool(model_turn_lag)
        self.params = _checked_params(preview_steps, dt)
        self.tau = _checked_tau(turn_time_constant, self.params.dt)
        self.turn_time_constant = self.tau
        self.reward_type = reward
        self.preview_steps = int(preview_steps)
        self.render_mode = render_mode
        self.max_track_error = _checked_max_track_error(max_track_error)
        self.init_ranges = self._spread_ranges(
            init_along=init_along, init_lateral=init_lateral, init_heading=init_heading, init_v=init_v, init_omega=init_omega
        )
        self._set_up_path(path, episode_duration)
        self._set_up_start(path, start)
        self.observation_space = self._observation_space()
        self.action_space = spaces.Box(low=-1.0, high=1.0, shape=(2,), dtype=np.float32)
        self._worst_on_track_reward = worst_on_track_reward(reward, self.max_track_error)

        # Plant state: axle pose and measured velocities, the low-level turning ramp, the last command.
        self._z = np.zeros(5)
        self._omega_ramp = 0.0
        self._cmd = np.zeros(2)
        self._k = 0
        self._trail: list[np.ndarray] = []
        self._renderer: Any = None

    # ------------------------------------------------------------------ construction
    def _spread_ranges(self, **ranges: float | Sequence[float]) -> dict[str, tuple[float, float]]:
        # (low, high) of every spread-start variable; headings and velocities must lie inside their limits.
        init_ranges = {name: _as_range(name, value) for name, value in ranges.items()}
        p = self.params
        limits = {"init_heading": (-np.pi, np.pi), "init_v": (p.v_min, p.v_max), "init_omega": (-p.omega_max, p.omega_max)}
        for name, (lo_lim, hi_lim) in limits.items():
            lo, hi = init_ranges[name]
            if lo < lo_lim or hi > hi_lim:
                raise ValueError(f"{name}=({lo}, {hi}) must lie inside [{lo_lim:g}, {hi_lim:g}]")
        return init_ranges

    def _set_up_path(self, path: str | ReferencePath, episode_duration: float | None) -> None:
        # The preview must never need more than the stored tail (a margin of 1 s beyond the preview).
        self._tail = self.preview_steps * self.params.dt + 1.0
        self.path_name = path.name if isinstance(path, ReferencePath) else path
        self._fixed_path: ReferencePath | None = None
        if isinstance(path, ReferencePath):
            if path.max_curvature > KAPPA_BOUND:
                raise ValueError(f"the path's curvature {path.max_curvature:.3f} 1/m exceeds KAPPA_BOUND = {KAPPA_BOUND} 1/m")
            self._fixed_path = path
        elif path != "random":
            self._fixed_path = make_path(path, tail=self._tail)
        if episode_duration is not None and not (np.isfinite(episode_duration) and episode_duration >= self.params.dt):
            raise ValueError(f"episode_duration={episode_duration!r} must be None or a finite number >= dt (seconds)")
        if self._fixed_path is None:
            self.episode_duration = NAMED_DURATION if episode_duration is None else float(episode_duration)
        else:
            if episode_duration is not None and episode_duration > self._fixed_path.duration + 1e-9:
                raise ValueError(
                    f"episode_duration={episode_duration!r} exceeds the duration {self._fixed_path.duration:.3f} s "
                    f"of path {self.path_name!r}"
                )
            self.episode_duration = self._fixed_path.duration if episode_duration is None else float(episode_duration)
        self.n_steps = int(np.floor(self.episode_duration / self.params.dt + 1e-9))
        """Steps of a full episode; it is truncated after them."""
        self.reference: ReferencePath | None = self._fixed_path
        """The current reference path (for ``random``: None until the first reset)."""

    def _set_up_start(self, path: str | ReferencePath, start: str | None) -> None:
        # Every start must be on the track, or the episode would end at its first step.
        self.start_mode = start if start is not None else ("spread" if path == "random" else "fixed")
        self._fixed_start = np.zeros(5)
        if self.path_name == "straight" and not isinstance(path, ReferencePath):
            self._fixed_start[1] = STRAIGHT_START_OFFSET
        if self.start_mode == "spread":
            reach = np.hypot(*(max(abs(v) for v in self.init_ranges[k]) for k in ("init_along", "init_lateral")))
        else:
            reach = float(np.hypot(*self._fixed_start[:2]))
        if reach >= self.max_track_error:
            raise ValueError(
                f"max_track_error={self.max_track_error!r} must exceed the largest start error {reach:.3f} m "
                f"of start={self.start_mode!r}"
            )

    def _observation_space(self) -> spaces.Box:
        # The bounds are provable (see the class docstring); 1% margins absorb round-off.
        p = self.params
        v_ref = self._fixed_path.v_ref if self._fixed_path is not None else V_REF
        e_max = 1.01 * (self.max_track_error + (max(abs(p.v_min), p.v_max) + p.l * p.omega_max + v_ref) * p.dt)
        reach_preview = 1.01 * v_ref * self.preview_steps * p.dt + 1e-6
        high_err = [e_max, e_max, np.pi, p.v_max, p.omega_max, p.v_max, p.omega_max]
        low_err = [-e_max, -e_max, -np.pi, p.v_min, -p.omega_max, p.v_min, -p.omega_max]
        high_prev = np.tile([reach_preview, reach_preview, KAPPA_BOUND * reach_preview], self.preview_steps)
        low = np.concatenate([low_err, -high_prev]).astype(np.float32)
        high = np.concatenate([high_err, high_prev]).astype(np.float32)
        assert obs_dim(self.preview_steps) == low.shape[0]
        return spaces.Box(low=low, high=high, dtype=np.float32)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode (a new path on ``random``); see the class docstring for the start states."""
        super().reset(seed=seed)
        options = dict(options or {})
        start_error = options.pop("start_error", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; allowed: start_error")
        if self._fixed_path is None:
            self.reference = make_path("random", rng=self.np_random, tail=self._tail, duration=self.episode_duration)
        if start_error is not None:
            e = self._check_start(start_error)
        elif self.start_mode == "spread":
            lo, hi = np.array([self.init_ranges[k] for k in self.init_ranges]).T
            e = self.np_random.uniform(lo, hi)
        else:
            e = self._fixed_start.copy()
        ref0 = self.reference.pose(0.0)
        self._z = np.concatenate([pose_from_error(ref0, e[:3], self.params.l), e[3:5]])
        self._omega_ramp = float(e[4])
        self._cmd = np.array(e[3:5], dtype=float)
        self._k = 0
        self._trail = [self._z[:2].copy()]
        obs, err, ref = self._observe()
        return obs, self._info(err, ref, 0.0)

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply one velocity command for ``dt``; see the class docstring for the reward and the episode end."""
        if self.reference is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=float)
        if a.shape not in ((2,), (1, 2)):
            raise ValueError(f"action must have shape (2,), got {a.shape}")
        a = a.reshape(2)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action {a.tolist()} is not finite; actions must be finite numbers in [-1, 1]")
        v_cmd, omega_cmd = action_to_command(np.clip(a, -1.0, 1.0), self.params)
        p = self.params
        # Round-off of the affine map must not push the command past the limits.
        v_cmd = float(np.clip(v_cmd, p.v_min, p.v_max))
        omega_cmd = float(np.clip(omega_cmd, -p.omega_max, p.omega_max))
        z, self._omega_ramp = plant_step(self._z, self._omega_ramp, v_cmd, omega_cmd, p, self.tau, PLANT_SUBSTEPS)
        # The lag cannot exceed its bounded target; the clip only guards round-off (as plant_step does for v).
        z[4] = float(np.clip(z[4], -p.omega_max, p.omega_max))
        self._z = z
        self._cmd = np.array([v_cmd, omega_cmd])
        self._k += 1
        self._trail.append(z[:2].copy())
        obs, err, ref = self._observe()
        x_e, y_e = float(err[0]), float(err[1])
        reward = float(REWARD_FUNCTIONS[self.reward_type](x_e, y_e))
        terminated = bool(np.hypot(x_e, y_e) > self.max_track_error)
        truncated = self._k >= self.n_steps
        penalty = 0.0
        if terminated:
            penalty = self._worst_on_track_reward * max(self.n_steps - self._k, 0)
            reward += penalty
        return obs, reward, terminated, truncated, self._info(err, ref, penalty)

    def render(self) -> np.ndarray | None:
        """An ``(480, 480, 3)`` uint8 frame if ``render_mode="rgb_array"``, else None."""
        if self.render_mode != "rgb_array":
            return None
        if self.reference is None:
            raise RuntimeError("call reset() before render()")
        from ugv_envs.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer()
        ref = self.reference
        t = self._k * self.params.dt
        s_end = min(ref.length, ref.v_ref * (self.n_steps * self.params.dt + self._tail))
        n_nominal = int(np.searchsorted(ref.s, ref.v_ref * self.n_steps * self.params.dt)) + 1
        mask = ref.s <= s_end
        path_xy = np.stack([ref.x[mask], ref.y[mask]], axis=-1)
        future = ref.pose(t + self.params.dt * np.arange(1, self.preview_steps + 1))
        cp = control_point(self._z, self.params)
        return self._renderer.draw(
            path_xy,
            min(n_nominal, path_xy.shape[0]),
            self._z[:3].copy(),
            (float(cp[0]), float(cp[1])),
            ref.pose(t),
            future[:, :2],
            np.array(self._trail),
            title=f"{self.path_name}  t = {t:.1f} s",
        )

    def close(self) -> None:
        """Release the renderer (calling it twice is fine)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ project API
    def prediction_model(self) -> Any:
        """The MPC's view of this robot: ``UGVPredictionModel(params, preview_steps, reward)``, or its lagged form with
        ``model_turn_lag`` (picklable)."""
        from ugv_envs.prediction import LaggedUGVPredictionModel, UGVPredictionModel

        cls = LaggedUGVPredictionModel if self.model_turn_lag else UGVPredictionModel
        return cls(params=self.params, preview_steps=self.preview_steps, reward=self.reward_type)

    @property
    def plant_state(self) -> np.ndarray:
        """A copy of the plant state ``[x, y, psi, v, omega]`` (axle pose, measured velocities)."""
        return self._z.copy()

    @property
    def last_command(self) -> np.ndarray:
        """A copy of the last velocity command ``[v_cmd, omega_cmd]``."""
        return self._cmd.copy()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # matplotlib figures are rebuilt on demand
        return state

    # ------------------------------------------------------------------ helpers
    def _check_start(self, start_error: Any) -> np.ndarray:
        e = np.asarray(start_error, dtype=float)
        p = self.params
        if e.shape != (5,) or not np.all(np.isfinite(e)):
            raise ValueError(f"start_error={start_error!r} must be 5 finite numbers [x_e, y_e, psi_e, v, omega]")
        if not (p.v_min <= e[3] <= p.v_max and abs(e[4]) <= p.omega_max):
            raise ValueError(f"start_error velocities ({e[3]}, {e[4]}) must lie within v in [{p.v_min}, {p.v_max}], "
                             f"|omega| <= {p.omega_max}")  # fmt: skip
        if np.hypot(e[0], e[1]) >= self.max_track_error:
            raise ValueError(f"start_error position error {np.hypot(e[0], e[1]):.3f} m is off the track "
                             f"(max_track_error={self.max_track_error})")  # fmt: skip
        return e

    def _observe(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        assert self.reference is not None
        dt = self.params.dt
        t = self._k * dt
        ref_now = self.reference.pose(t)
        future = self.reference.pose(t + dt * np.arange(1, self.preview_steps + 1))
        err = frenet_error(self._z[:3], ref_now, self.params.l)
        obs = np.empty(self.observation_space.shape, dtype=np.float32)
        obs[:3] = err
        obs[3:5] = self._z[3:5]
        obs[5:7] = self._cmd
        obs[PREVIEW_START:] = preview(ref_now, future)
        return obs, err, ref_now

    def _info(self, err: np.ndarray, ref_pose: np.ndarray, penalty: float) -> dict[str, Any]:
        assert self.reference is not None
        t = self._k * self.params.dt
        cp = np.array(control_point(self._z, self.params), dtype=float)
        s_ref = self.reference.v_ref * t
        return {
            "tracking_error": float(np.hypot(err[0], err[1])),
            "x_e": float(err[0]),
            "y_e": float(err[1]),
            "psi_e": float(err[2]),
            "progress": self.reference.project(cp, s_ref, window=self.max_track_error + 1.0),
            "reference_progress": float(s_ref),
            "reference_pose": np.array(ref_pose, dtype=float),
            "pose": self._z[:3].copy(),
            "time": float(t),
            "termination_penalty": float(penalty),
        }
