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
    """Check that ``model`` implements :class:`PredictionModel` consistently, as SB3's ``check_env`` checks an env.

    Run at construction (policy and solver), so that a model that cannot work fails there with a message that names
    the member, rather than later inside CasADi or the solver. It checks that every member is present, that the sizes
    are ints of the right sign and ``dt`` a positive number, and, on one symbolic evaluation, that the CasADi members
    agree with ``nx``, ``nu``, ``nr`` and ``n_value``, and that ``bounds()`` has the sizes ``(nx, nx, nu, nu)``.

    :raises TypeError: naming the members ``model`` lacks
    :raises ValueError: naming a size, shape or value that disagrees with the others
    """
    missing = [
        name
        for name in (*PredictionModel.__annotations__, *(m for m in dir(PredictionModel) if not m.startswith("_")))
        if not hasattr(model, name)
    ]
    if missing:
        raise TypeError(f"{type(model).__name__} is not a PredictionModel: it lacks {sorted(set(missing))}.")
    _check_sizes(model)
    _check_dynamics(model, "discrete_dynamics", required=True)
    _check_dynamics(model, "dynamics", required=False)
    _check_expressions(model)
    _check_bounds(model)


def _is_int(value: Any, low: int) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)) and value >= low


def _check_sizes(model: Any) -> None:
    name = type(model).__name__
    for attribute, low in (("nx", 1), ("nu", 1), ("nr", 0), ("n_value", 1), ("max_horizon", 1)):
        value = getattr(model, attribute)
        if not _is_int(value, low):
            raise ValueError(f"{name}.{attribute}={value!r} must be an int >= {low}.")
    dt = model.dt
    if not (isinstance(dt, (int, float, np.floating)) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"{name}.dt={dt!r} must be a finite number > 0 (the control period in seconds).")


def _numel(shape: tuple[int, int]) -> int:
    return int(shape[0] * shape[1])


def _check_dynamics(model: Any, member: str, required: bool) -> None:
    """``member()`` must be ``Function([x (nx), u (nu)], [x_next (nx), ...])``. The continuous ``dynamics`` is read
    only by the DMPC Lie stage: a model that raises ``NotImplementedError`` there is let through."""
    name = type(model).__name__
    try:
        f = getattr(model, member)()
    except NotImplementedError:
        if required:
            raise
        return
    expected = f"Function([x ({model.nx},), u ({model.nu},)], [x_next ({model.nx},)]) by nx={model.nx}, nu={model.nu}"
    if not isinstance(f, ca.Function):
        raise ValueError(f"{name}.{member}() returned {type(f).__name__}; expected a casadi.Function {expected}.")
    if f.n_in() != 2 or f.n_out() < 1:
        raise ValueError(f"{name}.{member}() is {f} ({f.n_in()} inputs, {f.n_out()} outputs); expected {expected}.")
    sizes = (_numel(f.size_in(0)), _numel(f.size_in(1)), _numel(f.size_out(0)))
    if sizes != (model.nx, model.nu, model.nx):
        raise ValueError(
            f"{name}.{member}() is {f}: x of {sizes[0]}, u of {sizes[1]}, x_next of {sizes[2]} entries, which disagrees "
            f"with the model's sizes; expected {expected}. Make nx and nu the sizes the dynamics use."
        )


def _evaluated(model: Any, member: str, **args: ca.SX) -> ca.SX:
    """``model.member(*args)`` on symbols, with a failure inside it (an index past ``nx``, say) named by member."""
    try:
        return ca.SX(getattr(model, member)(*args.values()))
    except Exception as e:
        shapes = ", ".join(f"{label} ({a.numel()},)" for label, a in args.items())
        lines = [line for line in str(e).splitlines() if line.strip()] or [""]
        raise ValueError(
            f"{type(model).__name__}.{member}({shapes}) failed on CasADi symbols of the model's sizes nx={model.nx}, "
            f"nu={model.nu}, nr={model.nr}: {type(e).__name__}: {lines[-1].strip()}"
        ) from e


def _check_expressions(model: Any) -> None:
    """``value_input`` gives ``n_value`` entries and (a differentiable) ``reward`` a scalar, on symbols of nx, nu, nr."""
    name = type(model).__name__
    x, u, ref = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("ref", model.nr)
    value = _evaluated(model, "value_input", x=x, ref=ref)
    if value.numel() != model.n_value:
        raise ValueError(
            f"{name}.value_input(x, ref) has {value.numel()} entries, but {name}.n_value={model.n_value}: they must agree "
            "(n_value is the critic's input size)."
        )
    if model.reward_is_differentiable:
        reward = _evaluated(model, "reward", x=x, u=u, ref=ref)
        if reward.numel() != 1:
            raise ValueError(f"{name}.reward(x, u, ref) has shape {reward.shape}; expected a scalar.")


def _check_bounds(model: Any) -> None:
    name = type(model).__name__
    bounds = model.bounds()
    labels, sizes = ("x_lb", "x_ub", "u_lb", "u_ub"), (model.nx, model.nx, model.nu, model.nu)
    if not isinstance(bounds, (tuple, list)) or len(bounds) != 4:
        raise ValueError(f"{name}.bounds() must return (x_lb (nx,), x_ub (nx,), u_lb (nu,), u_ub (nu,)), got {bounds!r}.")
    arrays = [np.asarray(b, dtype=float).reshape(-1) for b in bounds]
    for label, size, array in zip(labels, sizes, arrays, strict=True):
        if array.shape != (size,):
            raise ValueError(f"{name}.bounds() gives {label} of {array.size} entries; expected {size} (nx={model.nx}, "
                             f"nu={model.nu}).")  # fmt: skip
    for lo, hi, what in ((arrays[0], arrays[1], "x"), (arrays[2], arrays[3], "u")):
        if np.any(lo > hi):
            raise ValueError(f"{name}.bounds(): {what}_lb > {what}_ub at entries {np.flatnonzero(lo > hi).tolist()}.")


FAST_PATH_MEMBERS: tuple[str, ...] = ("observation_function", "shift_function", "action_function")
"""The optional CasADi forms of ``split_observation``, ``shift_state`` and ``action_from_plan``."""


def has_fast_path(model: Any) -> bool:
    """True if ``model`` offers all of :data:`FAST_PATH_MEMBERS` (the solver then fuses them into its CasADi calls)."""
    return all(callable(getattr(model, name, None)) for name in FAST_PATH_MEMBERS)
