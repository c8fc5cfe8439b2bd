"""The cart-pole's prediction model: what an MPC needs to plan for it (the ``sb3_dvmpc.mpc`` interface).

This implements ``sb3_dvmpc.mpc.interface.PredictionModel`` structurally, and its ``OptionalMembers`` (Expert's, the
continuous dynamics, the residuals, the shift, the hints, the mirror maps, the safe action, and the value input of
observation batches as numpy or torch, the critic's own form); it does not import ``sb3_dvmpc``. Each map of a
control step is written once, in CasADi: the MPC evaluates it on numpy from there.

Frames and states
-----------------
The frame is fixed (the rail's), and the task has no moving reference: the goal is always the upright pole over the
rail's centre, which the cost functions carry themselves. So there are no reference entries, ``nr = 0``. The MPC's
state is the nominal model's ``x = [x, x_dot, theta, theta_dot]`` with ``theta = atan2(sin, cos)`` of the
observation, and its input the force ``u = [F]`` in N. The nominal model has no actuator lag, so the plant's lagged
force ``obs[5]`` is not part of it; the action is the first planned force itself (normalised).

The observation wraps the angle and a plan does not, so :meth:`shift_function` shifts a plan's angles by a multiple of
``2 pi`` to meet the next observation's (the frame itself does not move): a warm start stays consistent when the pole
swings through the bottom, where ``atan2`` jumps.

Value input
-----------
``[x, cos theta, sin theta, x_dot, theta_dot, e]``: the observation's first five entries, continuous in the angle, and
the pole's energy error ``e = E / (m g l) - 1``, where ``E = 1/2 I theta_dot^2 + m g l cos theta`` is the pole's energy
about the hinge (``I = 4/3 m l^2``, ``l`` the half length), so ``e = 2 l theta_dot^2 / (3 g) + cos theta - 1``: 0 at the
upright rest and on every swing that reaches it, -2 hanging still.

Why the energy: the default value is concave in its input. A concave function of the first five entries alone ranks
hanging still above a fast swing at the bottom (both have ``cos theta = -1``, and the swing is further from the goal's
``theta_dot = 0``), the opposite of the true swing-up value, so a plan too short to see the top has no reason to
pump. With ``e`` among the inputs a concave value can rank them right (``e = 0`` against -2): it is the energy-shaping
idea of swing-up control (Astrom and Furuta, 2000) given to the value. ``value_energy=False`` is the five-entry input
of the design before.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from cartpole_envs import symmetry
from cartpole_envs.model import NU, NX, CartPoleParams, casadi_discrete_dynamics, casadi_dynamics, lagged_force, lagged_step
from cartpole_envs.rewards import REWARD_FUNCTIONS, REWARD_TYPES, dense_residuals
from robot_common.angles import nearest_turns
from robot_common.shift import with_measured_state

VALUE_INDEX: tuple[int, ...] = (0, 1, 2, 3, 4)
"""Observation entries that form the value input (the energy error follows them, see the module docstring)."""
STATE_SCALE: tuple[float, ...] = (1.0, 1.0, 1.0, 2.0, 5.0)
"""Typical magnitudes of the first five value inputs."""
ENERGY_SCALE: float = 0.5
"""Typical magnitude of the energy error in the value input: half a ``m g l``, so that under the default envelope the
hanging rest's energy deficit (-2) weighs more than the swing's speed at the bottom (7.7 rad/s, 1.5 speed scales)."""
MAX_HORIZON: int = 200
"""The longest horizon a model accepts: one default episode (10 s); the observation limits none, having no preview."""

# Expert MPC weights, on the error [x, 1 - cos theta, sin theta, x_dot, theta_dot] and the input [F] (Q_N = Q), tuned
# by hand on the hanging starts at N = 40 (tests/test_cartpole_swingup.py prints the table). The angle's weight is on
# both (1 - cos) and sin, so that the pole's error is 2 (1 - cos theta) in all (periodic, smooth, largest hanging
# down); the cart's position weight keeps it on the rails. Speed weights of 1 make hanging still the RTI's local
# minimum (it never pumps); 0.1 lets it pump. The force weight trades speed for robustness: R = 1e-3 swings up at tau = 0
# but is bang-bang and loses the pole under a 0.02 s lag; R = 0.2 swings up and holds every start at tau = 0 and 0.1 s;
# R = 1 never swings up.
EXPERT_Q: tuple[float, ...] = (1.0, 10.0, 10.0, 0.1, 0.1)
EXPERT_R: tuple[float, ...] = (0.2,)
EXPERT_QN: tuple[float, ...] = (1.0, 10.0, 10.0, 0.1, 0.1)


def _cat_tensor(a: Any, b: Any) -> Any:
    """``torch.cat([a, b], dim=-1)`` without importing torch here (the robot package does not depend on it)."""
    import torch

    return torch.cat([a, b], dim=-1)


class CartPolePredictionModel:
    """The nominal cart-pole and the swing-up task of the cart-pole envs.

    :param params: the robot's physical parameters (the env's)
    :param reward: ``"dense"`` (differentiable, a sum of squares) or ``"sparse"`` (0 in the upright target, else -1)
    :param value_energy: append the pole's energy error to the value input (the default; see the module docstring);
        ``False`` is the five-entry input of the design before
    """

    nx: int = NX
    nu: int = NU
    nr: int = 0
    max_horizon: int = MAX_HORIZON

    def __init__(self, params: CartPoleParams | None = None, reward: str = "dense", value_energy: bool = True) -> None:
        if reward not in REWARD_TYPES:
            raise ValueError(f"reward={reward!r} is not allowed; allowed: {REWARD_TYPES}.")
        if params is not None and not isinstance(params, CartPoleParams):
            raise ValueError(f"params={params!r} must be a CartPoleParams or None.")
        if not isinstance(value_energy, bool):
            raise ValueError(f"value_energy={value_energy!r} must be True or False.")
        self.params = params if params is not None else CartPoleParams()
        self.reward_type = reward
        self.value_energy = value_energy

    def __setstate__(self, state: dict[str, Any]) -> None:
        # A model pickled before the energy input existed keeps the value input it was trained with.
        self.__dict__.update({"value_energy": False, **state})

    def __repr__(self) -> str:
        energy = self.value_energy
        return f"CartPolePredictionModel(params={self.params!r}, reward={self.reward_type!r}, value_energy={energy})"

    def __eq__(self, other: object) -> bool:
        # The lagged model plans in other states (nx): a model of another kind, not an equal one.
        return isinstance(other, CartPolePredictionModel) and (self.nx, *self._key()) == (other.nx, *other._key())

    def __hash__(self) -> int:
        return hash(self._key())

    def _key(self) -> tuple[Any, ...]:
        return self.params, self.reward_type, self.value_energy

    @property
    def n_value(self) -> int:
        """Number of value inputs: 6 with the energy error, else 5."""
        return 6 if self.value_energy else 5

    @property
    def value_input_scale(self) -> tuple[float, ...]:
        """Typical magnitudes of the value input, a suggested ``ValueSpec.input_scale``."""
        return (*STATE_SCALE, ENERGY_SCALE) if self.value_energy else STATE_SCALE

    @property
    def value_input_goal(self) -> tuple[float, ...]:
        """The value input of the goal: the pole upright and at rest over the rail's centre (its own mirror image)."""
        return (0.0, 1.0, 0.0, 0.0, 0.0, 0.0) if self.value_energy else (0.0, 1.0, 0.0, 0.0, 0.0)

    @property
    def energy_coefficient(self) -> float:
        """``c`` in the energy error ``e = c theta_dot^2 + cos theta - 1``: ``2 l / (3 g)`` in s^2."""
        return 2.0 * self.params.pole_half_length / (3.0 * self.params.gravity)

    @property
    def dt(self) -> float:
        """Control period in seconds."""
        return self.params.dt

    @property
    def reward_is_differentiable(self) -> bool:
        """Only the dense reward can be a cost term."""
        return self.reward_type == "dense"

    @property
    def obs_dim(self) -> int:
        """Length of the observations this model reads."""
        return symmetry.OBS_DIM

    # ---- dynamics and the observation ------------------------------------------------------------------------------

    def dynamics(self) -> ca.Function:
        """The nominal cart-pole ``Function([x (4), u (1)], [x_dot (4)])``."""
        return casadi_dynamics(self.params)

    def discrete_dynamics(self) -> ca.Function:
        """One control period of the nominal cart-pole, ``Function([x (4), u (1)], [x_next (4)])``, by RK4 (the
        plant's integrator)."""
        return casadi_discrete_dynamics(self.params)

    def _check_horizon(self, horizon: int) -> None:
        if not 1 <= horizon <= self.max_horizon:
            raise ValueError(f"horizon={horizon} is outside the allowed range 1..{self.max_horizon}.")

    # ---- the task ------------------------------------------------------------------------------------------------

    @staticmethod
    def _task(x: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
        # The state in the rewards' coordinates (x, cos theta, sin theta, x_dot, theta_dot).
        return x[0], ca.cos(x[2]), ca.sin(x[2]), x[1], x[3]

    def value_input(self, x: ca.SX, ref: ca.SX) -> ca.SX:
        """``[x, cos theta, sin theta, x_dot, theta_dot, e]`` of a predicted state (without ``e`` if
        ``value_energy`` is off)."""
        del ref
        s = ca.vertcat(*self._task(x))
        return ca.vertcat(s, self.energy_coefficient * x[3] ** 2 + ca.cos(x[2]) - 1) if self.value_energy else s

    def value_input_from_obs(self, obs: Any) -> Any:
        """``obs[..., :5]`` and the energy error, for numpy arrays or torch tensors ``(..., 7)``."""
        s = obs[..., list(VALUE_INDEX)]
        if not self.value_energy:
            return s
        e = (self.energy_coefficient * obs[..., 4] ** 2 + obs[..., 1] - 1)[..., None]  # (..., 1)
        if isinstance(obs, np.ndarray):
            return np.concatenate([s, e], axis=-1)
        return _cat_tensor(s, e)

    def reward_residuals(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX | None:
        """``rho`` with ``reward = -|rho|^2`` for the dense reward (``cartpole_envs.rewards.dense_residuals``), else
        ``None``."""
        del u, ref
        if self.reward_type != "dense":
            return None
        return dense_residuals(*self._task(x))

    def reward(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX:
        """The env's reward of a state (``cartpole_envs.rewards``)."""
        del u, ref
        return REWARD_FUNCTIONS[self.reward_type](*self._task(x))

    def tracking_error(self, x: ca.SX, ref: ca.SX, ref_rate: ca.SX) -> ca.SX:
        """``[x, 1 - cos theta, sin theta, x_dot, theta_dot]``: the error w.r.t. the upright rest over the centre."""
        del ref, ref_rate
        return ca.vertcat(x[0], 1 - ca.cos(x[2]), ca.sin(x[2]), x[1], x[3])

    def expert_weights(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Diagonal weights ``(Q (5,), R (1,), Q_N (5,))`` of the Expert MPC (see ``EXPERT_Q``)."""
        return np.array(EXPERT_Q), np.array(EXPERT_R), np.array(EXPERT_QN)

    def bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(x_lb, x_ub, u_lb, u_ub)``: the rail and the force limit; the speeds and the angle bounded by a large
        finite number."""
        p = self.params
        return p.x_lb, p.x_ub, p.u_lb, p.u_ub

    # ---- actions and the warm start ------------------------------------------------------------------------------

    def safe_action(self, x0: np.ndarray) -> np.ndarray:
        """Brake the cart: the force that would stop it within one period, within the limit (keeps it on the rail)."""
        p = self.params
        a = -p.total_mass * float(x0[1]) / p.dt / p.force_max
        return np.array([min(max(a, -1.0), 1.0)])

    # ---- symmetry (optional members of the interface: the replay buffer's mirror augmentation) ---------------------

    def mirror_obs(self, obs: Any) -> Any:
        """The mirror image about the rail's centre of observations ``(..., 7)`` (``cartpole_envs.symmetry``)."""
        return symmetry.mirror_obs(obs)

    def mirror_action(self, action: Any) -> Any:
        """The mirror image of actions ``(..., 1)``: the force negated (``cartpole_envs.symmetry``)."""
        return symmetry.mirror_action(action)

    # ---- the CasADi maps of a control step (required, and the optional shift) --------------------------------------

    def observation_function(self, horizon: int) -> ca.Function:
        """``Function([obs (7,)], [x0 (4,), ref (0, horizon + 1)])``: the initial MPC state ``[x, x_dot, atan2(sin,
        cos), theta_dot]`` and the (empty) references."""
        self._check_horizon(horizon)
        obs = ca.SX.sym("obs", self.obs_dim)
        x0 = self._initial_state(obs)
        return ca.Function("split_observation", [obs], [x0, ca.SX(0, horizon + 1)], ["obs"], ["x0", "ref"])

    def _initial_state(self, obs: ca.SX) -> ca.SX:
        return ca.vertcat(obs[0], obs[3], ca.atan2(obs[2], obs[1]), obs[4])

    def shift_function(self, n_states: int) -> ca.Function:
        """``Function([x (4, n_states), obs_prev, obs_next], [x (4, n_states)])``, states as columns: a plan in the
        next observation's angle convention.

        The frame is fixed, so only the angles change: all are shifted by the multiple of ``2 pi`` that brings the
        first one nearest to ``obs_next``'s angle ``atan2(sin, cos)`` (``robot_common.angles.nearest_turns``).
        """
        x = ca.SX.sym("x", self.nx, n_states)
        obs_prev, obs_next = ca.SX.sym("obs_prev", self.obs_dim), ca.SX.sym("obs_next", self.obs_dim)
        turns = nearest_turns(x[2, 0], ca.atan2(obs_next[2], obs_next[1]))
        out = ca.vertcat(x[:2, :], x[2, :] - 2 * math.pi * turns, x[3:, :])
        return ca.Function("shift_state", [x, obs_prev, obs_next], [out], ["x", "obs_prev", "obs_next"], ["x_shifted"])

    def action_function(self) -> ca.Function:
        """``Function([x0 (4,), u0 (1,)], [action (1,)])``: the normalised first planned force ``F_0 / force_max``,
        clipped to [-1, 1]."""
        x0, u0 = ca.SX.sym("x0", self.nx), ca.SX.sym("u0", NU)
        action = ca.fmin(ca.fmax(u0 / self.params.force_max, -1.0), 1.0)
        return ca.Function("action_from_plan", [x0, u0], [action], ["x0", "u0"], ["action"])


FORCE_LAG: dict[str, Any] = {"name": "force_time_constant", "prior": 0.0, "lower": 0.0, "upper": 1.0, "scale": 0.25}
"""The actuator lag ``tau`` in seconds as an identifiable parameter (``sb3_dvmpc.mpc.interface.ModelParameter``'s
fields): its prior 0 is the ideal actuator of the nominal model."""


class LaggedCartPolePredictionModel(CartPolePredictionModel):
    """The cart-pole's prediction model with the actuator lag in it, its time constant identified from the replay.

    The MPC's state gains the actuator's force ``F = obs[5]``: ``x = [x, x_dot, theta, theta_dot, F]``, and the model
    is :func:`cartpole_envs.model.lagged_step` with ``tau`` the declared parameter :data:`FORCE_LAG`. At the prior
    ``tau = 0`` the force is unused and every plan equals :class:`CartPolePredictionModel`'s; the shift puts the
    measured force into the shifted plan's first state, so that the warm start's check compares what the nominal
    model predicts. :func:`identification_residual` predicts the next measured force from the measured one and the
    action's command by the lag's exact solution (:func:`~cartpole_envs.model.lagged_force`); a transition in which the
    force neither moves nor is commanded to (the command equal to the force) does not excite the lag. The value input,
    the reward and Expert's error read the first four states. The continuous ``dynamics`` is not given.

    :param params: the robot's physical parameters (the env's)
    :param reward: ``"dense"`` or ``"sparse"``
    :param value_energy: the pole's energy error in the value input (see :class:`CartPolePredictionModel`)
    """

    nx: int = NX + 1
    model_parameters: tuple[dict[str, Any], ...] = (FORCE_LAG,)
    dynamics = None  # no continuous form at tau = 0: the Lie stage refuses this model by name

    def __repr__(self) -> str:
        return "Lagged" + super().__repr__()

    def parametric_dynamics(self) -> ca.Function:
        """``Function([x (5), u (1), p (1)], [x_next (5)])``: :func:`~cartpole_envs.model.lagged_step`, ``tau = p[0]``."""
        x, u, p = ca.SX.sym("x", self.nx), ca.SX.sym("u", NU), ca.SX.sym("p", 1)
        return ca.Function("F", [x, u, p], [lagged_step(x, u, p[0], self.params)], ["x", "u", "p"], ["x_next"])

    def discrete_dynamics(self) -> ca.Function:
        """The lagged model at the prior ``tau = 0``, ``Function([x (5), u (1)], [x_next (5)])``."""
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", NU)
        return ca.Function("F", [x, u], [self.parametric_dynamics()(x, u, FORCE_LAG["prior"])], ["x", "u"], ["x_next"])

    def identification_residual(self) -> ca.Function:
        """``Function([obs, action (1), next_obs, p (1)], [r (1)])``: the next observation's force less the lag's
        prediction of it."""
        obs, nxt = ca.SX.sym("obs", self.obs_dim), ca.SX.sym("next_obs", self.obs_dim)
        action, p = ca.SX.sym("action", NU), ca.SX.sym("p", 1)
        cmd = self.params.force_max * ca.fmin(ca.fmax(action[0], -1.0), 1.0)
        r = nxt[5] - lagged_force(obs[5], cmd, p[0], self.params.dt)
        return ca.Function("identification_residual", [obs, action, nxt, p], [r], ["obs", "action", "next_obs", "p"], ["r"])

    def bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The nominal bounds, and the force within its limit (the lag stays between its start and the command)."""
        x_lb, x_ub, u_lb, u_ub = super().bounds()
        f = self.params.force_max
        return np.append(x_lb, -f), np.append(x_ub, f), u_lb, u_ub

    def _initial_state(self, obs: ca.SX) -> ca.SX:
        return ca.vertcat(super()._initial_state(obs), obs[5])

    def shift_function(self, n_states: int) -> ca.Function:
        """The nominal shift, and the shifted plan's first force the next observation's measured one."""
        return with_measured_state(super().shift_function(n_states), self.nx, self.obs_dim, n_states, 4, lambda o: o[5])
