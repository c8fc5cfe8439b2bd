"""The prediction-model interface: what a robot package supplies so that :mod:`sb3_dvmpc.mpc` can plan for it.

``sb3_dvmpc`` knows nothing about any particular robot. A robot package implements this protocol (structurally: it
does not need to import ``sb3_dvmpc``), and an environment exposes it through a method ``prediction_model()`` so that
:class:`~sb3_dvmpc.DVMPC` can find it (``VecEnv.env_method("prediction_model")``). ``ugv_envs.prediction`` is the
reference implementation.

Conventions
-----------
* ``nx`` MPC states ``x``, ``nu`` MPC inputs ``u``, ``nr`` reference entries ``r`` per stage.
* The MPC plans over stages ``k = 0..N`` at the period ``dt``. ``split_observation`` returns the initial state and the
  reference of every stage, ``ref[k]`` being the reference at time ``k * dt``. References must be continuous (angles
  unwrapped) so that ``(ref[k+1] - ref[k]) / dt`` is the reference's rate of change, which the DMPC stage term uses.
* ``value_input(x, r)`` maps a predicted state and its reference to the critic's input (``n_value`` entries). The same
  map, applied to observations by ``value_input_from_obs``, gives the critic's training input: the two must agree on a
  state the model predicts exactly.
* All CasADi-valued members take and return ``casadi.SX``/``MX`` columns; all numpy members take ``(obs_dim,)`` or
  ``(B, obs_dim)`` arrays.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np


@runtime_checkable
class PredictionModel(Protocol):
    """A robot's nominal model, its references and its task, as the MPC needs them."""

    nx: int
    """Number of MPC states."""
    nu: int
    """Number of MPC inputs."""
    nr: int
    """Number of reference entries per stage."""
    n_value: int
    """Number of value-function inputs."""
    dt: float
    """Control period in seconds; the MPC's stage length."""
    max_horizon: int
    """Longest horizon N whose reference the observation carries (the env's preview length)."""
    reward_is_differentiable: bool
    """False for rewards such as the sparse box reward: modes that put the reward in the cost then refuse the model."""

    def dynamics(self) -> ca.Function:
        """The nominal continuous dynamics ``Function([x (nx), u (nu)], [x_dot (nx)])`` (the DMPC Lie stage reads it)."""
        ...

    def discrete_dynamics(self) -> ca.Function:
        """The nominal model over one period ``dt``, ``Function([x (nx), u (nu)], [x_next (nx)])``: the shooting map.
        The model integrates its own dynamics (the integrator it shares with its simulator), so the MPC has none."""
        ...

    def split_observation(self, obs: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """Initial MPC state ``(nx,)`` and stage references ``(horizon + 1, nr)`` from one observation ``(obs_dim,)``."""
        ...

    def value_input(self, x: ca.SX, ref: ca.SX) -> ca.SX:
        """Critic input ``(n_value,)`` of a predicted state ``x (nx,)`` and its reference ``ref (nr,)``."""
        ...

    def value_input_from_obs(self, obs: Any) -> Any:
        """Critic input ``(..., n_value)`` of observations ``(..., obs_dim)``; works on numpy arrays and torch tensors."""
        ...

    def reward(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX:
        """The env's per-step reward as a scalar CasADi expression (maximised); only used if differentiable."""
        ...

    def tracking_error(self, x: ca.SX, ref: ca.SX, ref_rate: ca.SX) -> ca.SX:
        """Error vector ``(n_err,)`` that the Expert MPC's diagonal quadratic cost penalises."""
        ...

    def expert_weights(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hand-tuned diagonal weights ``(Q (n_err,), R (nu,), Q_N (n_err,))`` of the Expert MPC."""
        ...

    def bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Finite box bounds ``(x_lb, x_ub, u_lb, u_ub)``, enforced as hard constraints on every stage."""
        ...

    def action_from_plan(self, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """Env action from the initial state and the first planned input (for the UGV: the normalised next command)."""
        ...

    def safe_action(self, x0: np.ndarray) -> np.ndarray:
        """A safe env action when no plan is available (for the UGV: brake at the acceleration limits)."""
        ...

    def shift_state(self, x: np.ndarray, obs_prev: np.ndarray, obs_next: np.ndarray) -> np.ndarray:
        """Express states ``(K, nx)`` planned in ``obs_prev``'s frame in ``obs_next``'s frame (identity if the MPC
        frame is fixed). Used to shift a warm start forward by one step, and to check that it is still consistent:
        the shifted plan's state 1 is compared with ``split_observation(obs_next)[0]``."""
        ...

    # Optional: least-squares form of the reward, for the exact Gauss-Newton curvature of the reward terms.
    # def reward_residuals(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX | None:
    #     """``rho`` with ``reward(x, u, ref) == -|rho|^2``, or None; absent or None means the MPC uses the
    #     Gauss-Newton form of ``-r = (sqrt(-r))^2`` instead (see ``sb3_dvmpc.mpc.costs``)."""

    # Optional fast path: CasADi forms of the three numpy maps that run on every control step. With all three,
    # MpcSolver fuses them into its own CasADi calls (the warm start's shift and consistency check, the cold guess
    # and the action), so that no numpy map runs between the calls of a step. Each must agree with its numpy
    # counterpart (a test per model); absent, the numpy members are used.
    # def observation_function(self, horizon: int) -> ca.Function:
    #     """``split_observation`` as ``Function([obs (obs_dim,)], [x0 (nx,), ref (nr, horizon + 1)])`` (references as
    #     columns); ``obs_dim`` is read from it, and observations of another length get a ``ValueError``."""
    # def shift_function(self, n_states: int) -> ca.Function:
    #     """``shift_state`` as ``Function([x (nx, n_states), obs_prev, obs_next], [x (nx, n_states)])``, states as
    #     columns."""
    # def action_function(self) -> ca.Function:
    #     """``action_from_plan`` as ``Function([x0 (nx,), u0 (nu,)], [action (n_act,)])``."""

    # Optional hints for the value network (absent: ones and zeros):
    # value_input_scale: tuple[float, ...]   # typical magnitude of each value input (the net reads it scaled)
    # value_input_goal: tuple[float, ...]    # the value input where the task is done, if there is one such point (the
    #                                        # net's input is centred there, and the untrained input-convex value peaks
    #                                        # there); must be a fixed point of mirror_obs when the model has one.
    #                                        # Absent: derived from a differentiable reward as its best steady state
    #                                        # (sb3_dvmpc.mpc.goal), with a warning; write value_input in error
    #                                        # coordinates (the goal of a reference at rest is the goal of any)

    # Optional: symmetry maps for replay augmentation. Absent means no augmentation.
    # def mirror_obs(self, obs: np.ndarray) -> np.ndarray: ...
    # def mirror_action(self, action: np.ndarray) -> np.ndarray: ...


def check_prediction_model(model: Any) -> None:
    """Raise ``TypeError`` naming what is missing if ``model`` does not implement :class:`PredictionModel`."""
    missing = [
        name
        for name in (*PredictionModel.__annotations__, *(m for m in dir(PredictionModel) if not m.startswith("_")))
        if not hasattr(model, name)
    ]
    if missing:
        raise TypeError(f"{type(model).__name__} is not a PredictionModel: it lacks {sorted(set(missing))}.")


FAST_PATH_MEMBERS: tuple[str, ...] = ("observation_function", "shift_function", "action_function")
"""The optional CasADi forms of ``split_observation``, ``shift_state`` and ``action_from_plan``."""


def has_fast_path(model: Any) -> bool:
    """True if ``model`` offers all of :data:`FAST_PATH_MEMBERS` (the solver then fuses them into its CasADi calls)."""
    return all(callable(getattr(model, name, None)) for name in FAST_PATH_MEMBERS)
