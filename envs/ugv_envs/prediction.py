"""The UGV's prediction model: what an MPC needs to plan for the robot (the ``sb3_dvmpc.mpc`` interface).

This implements ``sb3_dvmpc.mpc.interface.PredictionModel`` structurally, and its ``OptionalMembers`` (Expert's, the
continuous dynamics, the residuals, the shift, the hints, the mirror maps, the safe action, and the value input of
observation batches as numpy or torch, the critic's own form); it does not import ``sb3_dvmpc``. Each map of a
control step is written once, in CasADi: the MPC evaluates it on numpy from there.

Frames and states
-----------------
The MPC plans in the **current reference frame**: origin at the reference pose at time t, x axis along
``psi_ref(t)``. Its state is ``x = [x, y, psi, v, omega]`` of the axle centre, where ``v, omega`` are the **last
velocity command** ``obs[5:7]`` (the robot's input, which the MPC's accelerations integrate), not the lagged
measurement: the nominal model has no lag, so in it the velocity is the command, and the next command
``v + a dt`` must continue the last one rather than the lagging measurement. The input is ``u = [a, alpha]``. The
pose part ``(x_r, y_r, psi_r)`` of the stage reference ``ref[k]`` is the preview pose k (``ref[0]``'s is 0).

Stage reference
---------------
``ref[k] = (x_r, y_r, psi_r, v_r, omega_r)``: the preview pose k and the reference's own speed and turn rate over the
step that follows it, ``v_r = |P_(k+1) - P_k| / dt`` and ``omega_r = (psi_(k+1) - psi_k) / dt`` (the last stage
repeats the rate before it when the preview ends there).

Value input
-----------
``[x_e, y_e, psi_e, v - v_r, omega - omega_r]`` (``value_rates="relative"``, the default): the Frenet error of the
control point P w.r.t. the stage's reference pose, and the MPC's velocity states relative to the reference's motion.
The task's goal is then one point, the origin, on every path: on a curve the robot is on target when it turns at the
path's rate, and a value whose peak sits at ``omega = 0`` (the absolute rates, ``value_rates="absolute"``, the design
before) draws a DMPC plan, which follows the value alone, inside every turn. On an observation the rates are those of
preview pose 1, the command's ``obs[5:7]`` relative to them.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from robot_common.angles import nearest_turns, wrap_angle
from robot_common.shift import with_measured_state
from ugv_envs import symmetry
from ugv_envs.frenet import CMD_SLICE, PREVIEW_START
from ugv_envs.model import (
    NU,
    NX,
    UnicycleParams,
    action_to_command,
    casadi_discrete_dynamics,
    casadi_dynamics,
    command_to_action,
    lagged_turn_rate,
    lagged_unicycle_step,
)
from ugv_envs.paths import V_REF
from ugv_envs.rewards import REWARD_FUNCTIONS, REWARD_TYPES

VALUE_INDEX: tuple[int, ...] = (0, 1, 2, 5, 6)
"""Observation entries that form the value input (the last two relative to the reference's rates, see the module)."""
VALUE_RATES: tuple[str, ...] = ("relative", "absolute")
"""How the value input carries the velocities: relative to the reference's speed and turn rate, or as they are."""

# Expert MPC weights, on the tracking error [x_e, y_e, psi_e, v - v_ref, omega - omega_ref] and the inputs [a, alpha]
# (Q_N = Q), tuned at tau = 0 on every evaluation path (benchmarks/classic_tracking.py --tune). Near its optimum the
# tracking error hardly changes with the weights, and the optimum itself, with almost no heading weight, makes Expert
# MPC nearly the Naive one; these weights lie on that plateau with a real heading weight, which tracks better under the
# turning lag. The learned controllers are scored against this Expert, so a stronger Expert makes every score
# conservative.
EXPERT_Q: tuple[float, ...] = (5.0, 5.0, 0.5, 0.1, 0.1)
EXPERT_R: tuple[float, ...] = (0.01, 0.01)
EXPERT_QN: tuple[float, ...] = (5.0, 5.0, 0.5, 0.1, 0.1)


class UGVPredictionModel:
    """The nominal unicycle, the preview reference and the tracking task of the UGV envs.

    :param params: the robot's physical parameters (the env's)
    :param preview_steps: the env's preview length P; the longest horizon the observation supports
    :param reward: ``"dense"`` (``-(x_e^2 + y_e^2)``, differentiable) or ``"sparse"`` (``-0.5`` outside the 0.1 m box)
    :param value_rates: ``"relative"`` (the value input's velocities relative to the reference's, so that the goal is
        the origin on every path) or ``"absolute"`` (the velocities as they are, the design before; see the module)
    """

    nx: int = NX
    nu: int = NU
    nr: int = 5
    n_value: int = 5
    value_input_scale: tuple[float, ...] = (0.5, 0.5, 1.0, 0.5, 1.0)
    """Typical magnitudes of the value input, a suggested ``ValueSpec.input_scale``."""

    def __init__(
        self,
        params: UnicycleParams | None = None,
        preview_steps: int = 20,
        reward: str = "dense",
        value_rates: str = "relative",
    ) -> None:
        if reward not in REWARD_TYPES:
            raise ValueError(f"reward={reward!r} is not allowed; allowed: {REWARD_TYPES}.")
        if isinstance(preview_steps, bool) or not isinstance(preview_steps, (int, np.integer)) or preview_steps < 1:
            raise ValueError(f"preview_steps={preview_steps!r} must be an int >= 1.")
        if value_rates not in VALUE_RATES:
            raise ValueError(f"value_rates={value_rates!r} is not allowed; allowed: {VALUE_RATES}.")
        self.params = params if params is not None else UnicycleParams()
        self.preview_steps = int(preview_steps)
        self.reward_type = reward
        self.value_rates = value_rates

    @property
    def value_input_goal(self) -> tuple[float, ...]:
        """The value input of the tracking goal: the control point on the reference pose, with its heading, moving
        as the reference does (the mirror image of itself): the origin with relative rates, ``v = V_REF`` and
        ``omega = 0`` with absolute ones."""
        return (0.0, 0.0, 0.0, 0.0, 0.0) if self.value_rates == "relative" else (0.0, 0.0, 0.0, V_REF, 0.0)

    def _key(self) -> tuple[Any, ...]:
        return (self.params, self.preview_steps, self.reward_type, self.value_rates)

    def __repr__(self) -> str:
        return (
            f"UGVPredictionModel(params={self.params!r}, preview_steps={self.preview_steps}, reward={self.reward_type!r}, "
            f"value_rates={self.value_rates!r})"
        )

    def __eq__(self, other: object) -> bool:
        # The lagged model plans in other states (nx): a model of another kind, not an equal one.
        return isinstance(other, UGVPredictionModel) and (self.nx, *self._key()) == (other.nx, *other._key())

    def __hash__(self) -> int:
        return hash(self._key())

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Models pickled before value_rates existed read the velocities as they are.
        self.__dict__.update({"value_rates": "absolute", **state})

    @property
    def dt(self) -> float:
        """Control period in seconds."""
        return self.params.dt

    @property
    def max_horizon(self) -> int:
        """The preview length: the observation carries the reference for at most this many stages."""
        return self.preview_steps

    @property
    def reward_is_differentiable(self) -> bool:
        """Only the dense reward can be a cost term."""
        return self.reward_type == "dense"

    @property
    def obs_dim(self) -> int:
        """Length of the observations this model reads."""
        return PREVIEW_START + 3 * self.preview_steps

    # ---- dynamics and the observation ------------------------------------------------------------------------------

    def dynamics(self) -> ca.Function:
        """The nominal unicycle ``Function([x (5), u (2)], [x_dot (5)])``."""
        return casadi_dynamics(self.params)

    def discrete_dynamics(self) -> ca.Function:
        """One control period of the nominal unicycle, ``Function([x (5), u (2)], [x_next (5)])``, by RK4."""
        return casadi_discrete_dynamics(self.params)

    # ---- the task ------------------------------------------------------------------------------------------------

    def _frenet(self, x: Any, ref: Any) -> tuple[Any, Any, Any]:
        # Control point P expressed in the stage reference's frame; psi_e wrapped smoothly (atan2 is smooth off +-pi).
        l = self.params.l  # noqa: E741
        dx = x[0] + l * ca.cos(x[2]) - ref[0]
        dy = x[1] + l * ca.sin(x[2]) - ref[1]
        c, s = ca.cos(ref[2]), ca.sin(ref[2])
        dpsi = x[2] - ref[2]
        return c * dx + s * dy, -s * dx + c * dy, wrap_angle(dpsi)

    def value_input(self, x: ca.SX, ref: ca.SX) -> ca.SX:
        """``[x_e, y_e, psi_e, v - v_r, omega - omega_r]`` of a predicted state w.r.t. its stage reference (without
        the ``- v_r``, ``- omega_r`` with ``value_rates="absolute"``)."""
        x_e, y_e, psi_e = self._frenet(x, ref)
        if self.value_rates == "absolute":
            return ca.vertcat(x_e, y_e, psi_e, x[3], x[4])
        return ca.vertcat(x_e, y_e, psi_e, x[3] - ref[3], x[4] - ref[4])

    def value_input_from_obs(self, obs: Any) -> Any:
        """``obs[..., [0, 1, 2, 5, 6]]`` with the last two relative to the rates of preview pose 1 (see the module),
        for numpy arrays or torch tensors ``(..., obs_dim)``."""
        s = obs[..., list(VALUE_INDEX)]  # a copy (advanced indexing), numpy or torch: safe to write into
        if self.value_rates == "relative":
            first = obs[..., PREVIEW_START : PREVIEW_START + 3]  # (..., 3): pose 1 in the current frame
            s[..., 3] -= (first[..., 0] ** 2 + first[..., 1] ** 2) ** 0.5 / self.params.dt
            s[..., 4] -= first[..., 2] / self.params.dt
        return s

    def reward_residuals(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX | None:
        """``r`` with ``reward = -|r|^2`` (the dense reward is least squares in ``(x_e, y_e)``), else ``None``."""
        del u
        if self.reward_type != "dense":
            return None
        x_e, y_e, _ = self._frenet(x, ref)
        return ca.vertcat(x_e, y_e)

    def reward(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX:
        """The env's reward of a state (paper appendix B): dense ``-(x_e^2 + y_e^2)``, sparse ``-0.5`` outside the box."""
        del u
        x_e, y_e, _ = self._frenet(x, ref)
        return REWARD_FUNCTIONS[self.reward_type](x_e, y_e)

    def tracking_error(self, x: ca.SX, ref: ca.SX, ref_rate: ca.SX) -> ca.SX:
        """``[x_e, y_e, psi_e, v - v_ref, omega - omega_ref]``; the reference's speed and turn rate from its rate."""
        x_e, y_e, psi_e = self._frenet(x, ref)
        v_ref = ca.cos(ref[2]) * ref_rate[0] + ca.sin(ref[2]) * ref_rate[1]
        return ca.vertcat(x_e, y_e, psi_e, x[3] - v_ref, x[4] - ref_rate[2])

    def expert_weights(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Diagonal weights ``(Q (5,), R (2,), Q_N (5,))`` of the Expert MPC (see ``EXPERT_Q`` for how they were chosen)."""
        return np.array(EXPERT_Q), np.array(EXPERT_R), np.array(EXPERT_QN)

    def bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(x_lb, x_ub, u_lb, u_ub)``: velocity and acceleration limits; the pose bounded by a large finite number."""
        p = self.params
        return p.x_lb, p.x_ub, p.u_lb, p.u_ub

    # ---- the fallback action -------------------------------------------------------------------------------------

    def safe_action(self, x0: np.ndarray) -> np.ndarray:
        """Brake: move both commands toward zero at the acceleration limits."""
        p = self.params
        v = np.sign(x0[3]) * max(abs(x0[3]) - p.a_max * p.dt, 0.0)
        w = np.sign(x0[4]) * max(abs(x0[4]) - p.alpha_max * p.dt, 0.0)
        cmd = np.array([np.clip(v, p.v_min, p.v_max), np.clip(w, -p.omega_max, p.omega_max)])
        return np.clip(command_to_action(cmd, p), -1.0, 1.0)

    # ---- symmetry (optional members of the interface: the replay buffer's mirror augmentation) ---------------------

    def mirror_obs(self, obs: Any) -> Any:
        """The mirror image about the reference path of observations ``(..., obs_dim)`` (``ugv_envs.symmetry``)."""
        return symmetry.mirror_obs(obs)

    def mirror_action(self, action: Any) -> Any:
        """The mirror image of actions ``(..., 2)``: the turn command negated (``ugv_envs.symmetry``)."""
        return symmetry.mirror_action(action)

    # ---- the CasADi maps of a control step (required, and the optional shift) --------------------------------------

    def observation_function(self, horizon: int) -> ca.Function:
        """``Function([obs (obs_dim,)], [x0 (5,), ref (5, horizon + 1)])``: the initial MPC state (the axle centre in
        the reference frame, the last command) and the references (the preview poses and the reference's rates after
        each, see the module)."""
        if not 1 <= horizon <= self.preview_steps:
            raise ValueError(f"horizon={horizon} is outside the allowed range 1..{self.preview_steps} (the preview length).")
        obs = ca.SX.sym("obs", self.obs_dim)
        x0 = self._initial_state(obs)
        n_poses = min(horizon + 1, self.preview_steps)
        # The preview is interleaved pose by pose: read column-major, column j - 1 is pose j.
        poses = ca.horzcat(ca.SX.zeros(3, 1), ca.reshape(obs[PREVIEW_START : PREVIEW_START + 3 * n_poses], 3, n_poses))
        step = poses[:, 1:] - poses[:, :-1]  # (3, n_poses)
        rates = ca.vertcat(ca.sqrt(step[0, :] ** 2 + step[1, :] ** 2), step[2, :]) / self.params.dt
        if n_poses == horizon:
            rates = ca.horzcat(rates, rates[:, -1])
        ref = ca.vertcat(poses[:, : horizon + 1], rates[:, : horizon + 1])
        return ca.Function("split_observation", [obs], [x0, ref], ["obs"], ["x0", "ref"])

    def _initial_state(self, obs: ca.SX) -> ca.SX:
        """The MPC's initial state ``(nx,)``: the axle centre in the reference frame and the last command."""
        l = self.params.l  # noqa: E741
        return ca.vertcat(obs[0] - l * ca.cos(obs[2]), obs[1] - l * ca.sin(obs[2]), obs[2], obs[CMD_SLICE])

    def shift_function(self, n_states: int) -> ca.Function:
        """``Function([x (5, n_states), obs_prev, obs_next], [x (5, n_states)])``, states as columns: a plan re-expressed
        from ``obs_prev``'s reference frame in the next one.

        The reference is time-parameterised, so the next frame is ``obs_prev``'s preview pose 1. Headings are then
        shifted by the multiple of 2 pi that puts the first one nearest to ``obs_next``'s (wrapped) heading error
        (``robot_common.angles.nearest_turns``), so that a plan compares with the next initial state although the
        observation wraps angles.
        """
        x = ca.SX.sym("x", self.nx, n_states)
        obs_prev, obs_next = ca.SX.sym("obs_prev", self.obs_dim), ca.SX.sym("obs_next", self.obs_dim)
        dx, dy, dpsi = obs_prev[PREVIEW_START], obs_prev[PREVIEW_START + 1], obs_prev[PREVIEW_START + 2]
        c, s = ca.cos(dpsi), ca.sin(dpsi)
        px, py = x[0, :] - dx, x[1, :] - dy
        turns = nearest_turns(x[2, 0] - dpsi, obs_next[2])
        psi = x[2, :] - (dpsi + 2 * math.pi * turns)
        out = ca.vertcat(c * px + s * py, -s * px + c * py, psi, x[3:, :])
        return ca.Function("shift_state", [x, obs_prev, obs_next], [out], ["x", "obs_prev", "obs_next"], ["x_shifted"])

    def action_function(self) -> ca.Function:
        """``Function([x0 (5,), u0 (2,)], [action (2,)])``: the normalised next command ``command_to_action([v0 + a0 dt,
        omega0 + alpha0 dt])``, clipped to [-1, 1]."""
        p = self.params
        x0, u0 = ca.SX.sym("x0", self.nx), ca.SX.sym("u0", NU)
        action = command_to_action(ca.vertcat(x0[3] + u0[0] * p.dt, x0[4] + u0[1] * p.dt), p)
        return ca.Function("action_from_plan", [x0, u0], [ca.fmin(ca.fmax(action, -1.0), 1.0)], ["x0", "u0"], ["action"])


TURN_LAG: dict[str, Any] = {"name": "turn_time_constant", "prior": 0.0, "lower": 0.0, "upper": 2.0, "scale": 1.0}
"""The turning lag ``tau`` in seconds as an identifiable parameter (``sb3_dvmpc.mpc.interface.ModelParameter``'s
fields): its prior 0 is the nominal model (the MPC then plans as :class:`UGVPredictionModel`), its bounds cover the
envs' lags (the paper's 0 to 1 s) with room."""


class LaggedUGVPredictionModel(UGVPredictionModel):
    """The UGV's prediction model with the turning lag in it, its time constant identified from the replay.

    The MPC's state gains the measured turning rate's lag behind the command: ``x = [x, y, psi, v, omega_cmd, d]``,
    ``d = obs[4] - obs[6]`` (the measurement less the last command), and the model is
    :func:`ugv_envs.model.lagged_unicycle_step`, the lag's exact solution, with ``tau`` the declared parameter
    :data:`TURN_LAG`. At the prior ``tau = 0``, ``d`` is decoupled from the rest and every plan equals
    :class:`UGVPredictionModel`'s: the warm start's check reads the measured ``d`` (the shift puts it into the shifted
    plan's first state), so a lag the model does not predict never turns a warm start cold. The value input, the reward
    and Expert's error read the first five states, so the critic is the same function of the observation.

    :func:`identification_residual` predicts the next measured turning rate from the observation's measured rate,
    its last command and the action's new command, ramped within the acceleration limit as the robot's low-level
    controller does (``ugv_envs.model.command_rates``). That prediction is exact at the true ``tau`` wherever the last
    command is the ramp's end, i.e. unless the previous command exceeded the acceleration limit. A straight path at a
    constant speed, where the rate and the command stay zero, leaves ``tau`` unidentified: every value predicts the
    same rate there, and the fit keeps the prior. The continuous ``dynamics`` (DMPC's Lie stage) is not given.

    :param params: the robot's physical parameters (the env's)
    :param preview_steps: the env's preview length P
    :param reward: ``"dense"`` or ``"sparse"``
    :param value_rates: ``"relative"`` or ``"absolute"`` (see :class:`UGVPredictionModel`)
    """

    nx: int = NX + 1
    model_parameters: tuple[dict[str, Any], ...] = (TURN_LAG,)
    dynamics = None  # no continuous form at tau = 0: the Lie stage refuses this model by name

    def __repr__(self) -> str:
        return "Lagged" + super().__repr__()

    def parametric_dynamics(self) -> ca.Function:
        """``Function([x (6), u (2), p (1)], [x_next (6)])``: :func:`~ugv_envs.model.lagged_unicycle_step` with
        ``tau = p[0]``."""
        x, u, p = ca.SX.sym("x", self.nx), ca.SX.sym("u", NU), ca.SX.sym("p", 1)
        return ca.Function("F", [x, u, p], [lagged_unicycle_step(x, u, p[0], self.params)], ["x", "u", "p"], ["x_next"])

    def discrete_dynamics(self) -> ca.Function:
        """The lagged model at the prior ``tau = 0``, ``Function([x (6), u (2)], [x_next (6)])``."""
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", NU)
        x_next = self.parametric_dynamics()(x, u, TURN_LAG["prior"])
        return ca.Function("F", [x, u], [x_next], ["x", "u"], ["x_next"])

    def identification_residual(self) -> ca.Function:
        """``Function([obs, action (2), next_obs, p (1)], [r (1)])``: the next observation's measured turning rate
        less the lag's prediction of it (see the class)."""
        pr = self.params
        obs, nxt = ca.SX.sym("obs", self.obs_dim), ca.SX.sym("next_obs", self.obs_dim)
        action, p = ca.SX.sym("action", NU), ca.SX.sym("p", 1)
        w_cmd = ca.fmin(ca.fmax(action_to_command(ca.fmin(ca.fmax(action, -1.0), 1.0), pr)[1], -pr.omega_max), pr.omega_max)
        ramp0 = obs[CMD_SLICE][1]
        alpha = ca.fmin(ca.fmax((w_cmd - ramp0) / pr.dt, -pr.alpha_max), pr.alpha_max)
        r = nxt[4] - lagged_turn_rate(pr.dt, ramp0, obs[4], alpha, p[0])
        return ca.Function("identification_residual", [obs, action, nxt, p], [r], ["obs", "action", "next_obs", "p"], ["r"])

    def bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The nominal bounds, and the lag within twice the turning-rate limit (rate and command each stay inside it)."""
        x_lb, x_ub, u_lb, u_ub = super().bounds()
        w = 2.0 * self.params.omega_max
        return np.append(x_lb, -w), np.append(x_ub, w), u_lb, u_ub

    def _initial_state(self, obs: ca.SX) -> ca.SX:
        return ca.vertcat(super()._initial_state(obs), obs[4] - obs[CMD_SLICE][1])

    def shift_function(self, n_states: int) -> ca.Function:
        """The nominal shift, and the shifted plan's first lag the next observation's measured one: the warm start's
        check then compares what the nominal model predicts, and the lag is measured, not predicted, at every step."""
        lag = lambda o: o[4] - o[CMD_SLICE][1]  # noqa: E731
        return with_measured_state(super().shift_function(n_states), self.nx, self.obs_dim, n_states, 5, lag)
