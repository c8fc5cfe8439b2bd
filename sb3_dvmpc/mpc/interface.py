"""The prediction-model interface: what a robot package supplies so that :mod:`sb3_dvmpc.mpc` can plan for it.

``sb3_dvmpc`` knows nothing about any particular robot. A robot package implements this protocol (structurally: it
does not need to import ``sb3_dvmpc``), and an environment exposes it through a method ``prediction_model()`` so that
:class:`~sb3_dvmpc.DVMPC` can find it (``VecEnv.env_method("prediction_model")``). ``ugv_envs.prediction`` is the
reference implementation.

The contract has two parts. :class:`PredictionModel` is what every robot gives, each map written once in CasADi;
:class:`OptionalMembers` is what Expert, the Lie stage, the replay's symmetry and the value's hints read, each with a
default. :class:`ModelView` is the one place that resolves the optional part, and :func:`check_prediction_model`
names what is missing or inconsistent, as SB3's ``check_env`` does for an env.

Conventions
-----------
* ``nx`` MPC states ``x``, ``nu`` MPC inputs ``u``, ``nr`` reference entries ``r`` per stage.
* The MPC plans over stages ``k = 0..N`` at the period ``dt``. ``observation_function`` gives the initial state and the
  reference of every stage, ``ref[k]`` being the reference at time ``k * dt``. References must be continuous (angles
  unwrapped) so that ``(ref[k+1] - ref[k]) / dt`` is the reference's rate of change, which the DMPC stage term uses.
* ``value_input(x, r)`` maps a predicted state and its reference to the critic's input (``n_value`` entries). Applied
  to an observation's own state and stage-0 reference it is the critic's training input, so the value the MPC reads
  and the value the critic learns are one function.
* The CasADi members take and return ``casadi.SX``/``MX`` columns; the numpy forms take ``(obs_dim,)`` or
  ``(B, obs_dim)`` arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np


@dataclass(frozen=True)
class ModelParameter:
    """A physical parameter of a prediction model that DVMPC identifies from its replay (:mod:`sb3_dvmpc.identification`),
    such as an actuator's time constant.

    The model plans with ``prior`` until data move it, and never outside ``[lower, upper]``. ``scale`` is its typical
    magnitude: the prior's pull and the cap on each update are measured in it.

    :param name: an identifier, logged as ``model/<name>``
    :param prior: the value the model plans with before any identification, inside the bounds
    :param lower: the smallest value the fit may give
    :param upper: the largest value the fit may give, > ``lower``
    :param scale: the typical magnitude, > 0 (``None``: ``upper - lower``)
    """

    name: str
    prior: float
    lower: float
    upper: float
    scale: float | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise ValueError(f"ModelParameter.name={self.name!r} must be an identifier (it is logged as model/<name>).")
        values = (self.prior, self.lower, self.upper)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values) or not (
            self.lower <= self.prior <= self.upper and self.lower < self.upper
        ):
            raise ValueError(
                f"ModelParameter {self.name!r}: prior={self.prior!r}, lower={self.lower!r}, upper={self.upper!r} must be "
                "finite numbers with lower <= prior <= upper and lower < upper."
            )
        if self.scale is not None and not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"ModelParameter {self.name!r}: scale={self.scale!r} must be a finite number > 0 (or None).")

    @property
    def typical(self) -> float:
        """``scale``, or ``upper - lower`` when it is not given."""
        return float(self.scale) if self.scale is not None else float(self.upper - self.lower)


@runtime_checkable
class PredictionModel(Protocol):
    """What every robot must give: its model, the map from an observation to the MPC's problem, its task, its
    bounds and its action map, each written once in CasADi (numpy forms are derived from them, see
    :class:`ModelView`). Everything else is optional (:class:`OptionalMembers`)."""

    nx: int
    """Number of MPC states."""
    nu: int
    """Number of MPC inputs."""
    nr: int
    """Number of reference entries per stage (0 for a fixed task such as a swing-up)."""
    n_value: int
    """Number of value-function inputs."""
    dt: float
    """Control period in seconds; the MPC's stage length."""
    max_horizon: int
    """Longest horizon N whose reference the observation carries (the env's preview length)."""

    def discrete_dynamics(self) -> ca.Function:
        """The nominal model over one period ``dt``, ``Function([x (nx), u (nu)], [x_next (nx)])``: the shooting map.
        The model integrates its own dynamics (the integrator it shares with its simulator), so the MPC has none."""
        ...

    def observation_function(self, horizon: int) -> ca.Function:
        """The observation as the MPC's problem, ``Function([obs (obs_dim,)], [x0 (nx,), ref (nr, horizon + 1)])``:
        the initial state and the reference of every stage as columns. ``obs_dim`` is read from it, and observations
        of another length get a ``ValueError``."""
        ...

    def value_input(self, x: ca.SX, ref: ca.SX) -> ca.SX:
        """Critic input ``(n_value,)`` of a predicted state ``x (nx,)`` and its reference ``ref (nr,)``."""
        ...

    def reward(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX:
        """The env's per-step reward as a scalar CasADi expression (maximised); only used if differentiable."""
        ...

    def bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Finite box bounds ``(x_lb, x_ub, u_lb, u_ub)``, enforced as hard constraints on every stage."""
        ...

    def action_function(self) -> ca.Function:
        """The env action of a plan, ``Function([x0 (nx,), u0 (nu,)], [action (n_act,)])`` from the initial state and
        the first planned input (for the UGV: the normalised next command)."""
        ...


class OptionalMembers(Protocol):
    """What a robot may add, each read only by what needs it, through :class:`ModelView` (one place resolves them).
    An absent member, or one set to ``None``, takes the default named here."""

    reward_is_differentiable: bool
    """Default True. False for rewards such as the sparse box reward: modes that put the reward in the cost then refuse
    the model, and DVMPC trains DMPC."""
    value_input_scale: tuple[float, ...]
    """A value-net hint, default ones: the typical magnitude of each value input (the net reads it scaled)."""
    value_input_goal: tuple[float, ...]
    """A value-net hint: the value input where the task is done, if there is one such point (the net's input is
    centred there, and the untrained input-convex value peaks there); a fixed point of ``mirror_obs`` when the model
    has one. Absent: derived from a differentiable reward as its best steady state (:mod:`sb3_dvmpc.mpc.goal`), with a
    warning; write ``value_input`` in error coordinates (the goal of a reference at rest is the goal of any)."""

    model_parameters: tuple[Any, ...]
    """Default none. Parameters of the model that DVMPC identifies online from its replay (:mod:`sb3_dvmpc.identification`)
    and passes to the MPC as numbers, nothing rebuilt: :class:`ModelParameter` entries, or mappings with its fields (so
    that a robot package need not import ``sb3_dvmpc``). A model that declares them gives ``parametric_dynamics`` and
    ``identification_residual`` too, and its ``discrete_dynamics`` is ``parametric_dynamics`` at the priors."""

    def parametric_dynamics(self) -> ca.Function:
        """The shooting map with the declared parameters as an input, ``Function([x (nx), u (nu), p (n_p)], [x_next
        (nx)])``; required with ``model_parameters``, and equal to ``discrete_dynamics`` at the priors."""
        ...

    def identification_residual(self) -> ca.Function:
        """What identifies the parameters: ``Function([obs (obs_dim), action (n_act), next_obs (obs_dim), p (n_p)], [r
        (n_r)])``, the error of the model's prediction of a measured quantity over one env step, zero on every transition
        at the plant's true parameters. It is written in the observation's terms, so that it reads the replay as it is;
        a transition it cannot predict (an actuator limit hit, say) should give a large residual, which the fit's robust
        loss discounts. Required with ``model_parameters``."""
        ...

    def dynamics(self) -> ca.Function:
        """The continuous dynamics ``Function([x (nx), u (nu)], [x_dot (nx)])``; needed by DMPC's Lie stage only."""
        ...

    def tracking_error(self, x: ca.SX, ref: ca.SX, ref_rate: ca.SX) -> ca.SX:
        """Error vector ``(n_err,)`` that the Expert MPC's diagonal quadratic cost penalises (Expert needs it)."""
        ...

    def expert_weights(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hand-tuned diagonal weights ``(Q (n_err,), R (nu,), Q_N (n_err,))`` of the Expert MPC (Expert needs it)."""
        ...

    def reward_residuals(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX | None:
        """``rho`` with ``reward(x, u, ref) == -|rho|^2``, for the exact Gauss-Newton curvature of the reward terms;
        default None: the MPC uses the Gauss-Newton form of ``-r = (sqrt(-r))^2`` (:mod:`sb3_dvmpc.mpc.costs`), whose
        curvature is rank one, so a reward of several terms gives the QP no curvature across its gradient."""
        ...

    def shift_function(self, n_states: int) -> ca.Function:
        """Planned states in the previous observation's frame expressed in the next one's, ``Function([x (nx,
        n_states), obs_prev, obs_next], [x (nx, n_states)])``; default the identity (a fixed frame). It shifts the warm
        start forward by one step, and the shifted plan's state 1 is compared with the next ``x0``."""
        ...

    def safe_action(self, x0: np.ndarray) -> np.ndarray:
        """A safe env action when no plan is available (for the UGV: brake at the acceleration limits); default the
        action of the input nearest zero within the bounds."""
        ...

    def mirror_obs(self, obs: np.ndarray) -> np.ndarray:
        """A symmetry map of observations ``(B, obs_dim)`` for the replay's augmentation; default none."""
        ...

    def mirror_action(self, action: np.ndarray) -> np.ndarray:
        """The same symmetry on (normalised) actions ``(B, act_dim)``; default: actions kept as they are."""
        ...

    # Numpy forms of the required CasADi maps, default: derived from them (:class:`ModelView`). A model may give its
    # own where speed asks for it; each must agree with the CasADi map. The packaged robots give value_input_from_obs
    # alone: the critic reads it on every training batch, as torch tensors.
    def split_observation(self, obs: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """``observation_function`` on one observation: ``x0 (nx,)`` and the stage references ``(horizon + 1, nr)``."""
        ...

    def value_input_from_obs(self, obs: Any) -> Any:
        """``value_input`` of each observation's own state and stage-0 reference, on numpy arrays or torch tensors
        ``(..., obs_dim)``: the critic's training input."""
        ...

    def action_from_plan(self, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """``action_function`` on numpy arrays."""
        ...


OPTIONAL_MEMBERS: tuple[str, ...] = tuple(
    sorted({*OptionalMembers.__annotations__, *(m for m in vars(OptionalMembers) if not m.startswith("_"))})
)
"""The names :class:`ModelView` resolves (a model's own member if it has one that is not None, else the default)."""


def check_prediction_model(model: Any) -> None:
    """Check that ``model`` implements :class:`PredictionModel` consistently, as SB3's ``check_env`` checks an env.

    Run at construction (DVMPC and the policy), so that a model that cannot work fails there with a message that names
    the member, rather than later inside CasADi or the solver. It checks that every required member is present, that
    the sizes are ints of the right sign and ``dt`` a positive number, and, on one symbolic evaluation each, that the
    CasADi members agree with ``nx``, ``nu``, ``nr`` and ``n_value``, and ``bounds()`` with ``(nx, nx, nu, nu)``. The
    optional ``dynamics`` and ``shift_function`` are checked the same way where the model gives them; the others are
    checked where they are used (Expert's members by the mode that needs them).

    :raises TypeError: naming the required members ``model`` lacks
    :raises ValueError: naming a size, shape or value that disagrees with the others
    """
    if isinstance(model, ModelView):
        model = model.model
    missing = [
        name
        for name in (*PredictionModel.__annotations__, *(m for m in vars(PredictionModel) if not m.startswith("_")))
        if not hasattr(model, name) or getattr(model, name) is None
    ]
    if missing:
        raise TypeError(
            f"{type(model).__name__} is not a PredictionModel: it lacks {sorted(set(missing))} (the required members: "
            f"{sorted(REQUIRED_MEMBERS)}; see sb3_dvmpc.mpc.interface)."
        )
    _check_sizes(model)
    _check_dynamics(model, "discrete_dynamics", required=True)
    _check_dynamics(model, "dynamics", required=False)
    _check_expressions(model)
    _check_bounds(model)
    _check_maps(model)
    _check_parameters(model)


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
    only by the DMPC Lie stage: a model without it, or one that raises ``NotImplementedError`` there, is let through."""
    name = type(model).__name__
    if not required and getattr(model, member, None) is None:
        return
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
    if ModelView(model).reward_is_differentiable:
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


def _function_sizes(f: Any) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    return [f.size_in(i) for i in range(f.n_in())], [f.size_out(i) for i in range(f.n_out())]


def _check_function(model: Any, member: str, args: tuple[Any, ...], sizes_in: list[Any], sizes_out: list[Any]) -> ca.Function:
    """``member(*args)``, checked to be a ``casadi.Function`` whose inputs and first outputs have these sizes (``None``:
    any)."""
    name = type(model).__name__
    call = f"{name}.{member}({', '.join(map(str, args))})"
    f = getattr(model, member)(*args)
    if not isinstance(f, ca.Function):
        raise ValueError(f"{call} returned {type(f).__name__}; expected a casadi.Function.")
    got_in, got_out = _function_sizes(f)
    expected = f"inputs {sizes_in} and outputs {sizes_out}".replace("None", "any")
    ok = len(got_in) == len(sizes_in) and len(got_out) >= len(sizes_out)
    for got, want in zip(got_in + got_out[: len(sizes_out)], sizes_in + sizes_out, strict=False):
        ok = ok and (want is None or tuple(got) == tuple(want))
    if not ok:
        raise ValueError(f"{call} has inputs {got_in} and outputs {got_out}; expected {expected} by nx={model.nx}, "
                         f"nu={model.nu}, nr={model.nr}.")  # fmt: skip
    return f


def _check_maps(model: Any) -> None:
    """The observation, action and (optional) shift maps have the model's sizes, at the shortest and longest horizon."""
    nx, nu, nr = model.nx, model.nu, model.nr
    n_obs = None
    for horizon in sorted({1, model.max_horizon}):
        f = _check_function(model, "observation_function", (horizon,), [None], [(nx, 1), (nr, horizon + 1)])
        if f.size_in(0)[1] != 1 or (n_obs is not None and f.nnz_in(0) != n_obs):
            raise ValueError(f"{type(model).__name__}.observation_function({horizon}) reads {f.size_in(0)}; expected one "
                             "column of obs_dim entries, the same at every horizon.")  # fmt: skip
        n_obs = f.nnz_in(0)
    _check_function(model, "action_function", (), [(nx, 1), (nu, 1)], [None])
    if getattr(model, "shift_function", None) is not None:
        _check_function(model, "shift_function", (3,), [(nx, 3), (n_obs, 1), (n_obs, 1)], [(nx, 3)])


def _check_parameters(model: Any) -> None:
    """Declared parameters are :class:`ModelParameter` with distinct names; ``parametric_dynamics`` has the sizes
    ``(nx, nu, n_p) -> nx`` and equals ``discrete_dynamics`` at the priors, and ``identification_residual`` reads one
    transition and the parameters."""
    params = ModelView(model).model_parameters  # each entry validated as a ModelParameter
    if not params:
        return
    name, nx, nu = type(model).__name__, model.nx, model.nu
    if len({p.name for p in params}) != len(params):
        raise ValueError(f"{name}.model_parameters names {[p.name for p in params]}: the names must be distinct.")
    n_p = len(params)
    for member in ("parametric_dynamics", "identification_residual"):
        if getattr(model, member, None) is None:
            raise TypeError(f"{name} declares model_parameters but lacks {member}, which identifying them needs.")
    f = _check_function(model, "parametric_dynamics", (), [(nx, 1), (nu, 1), (n_p, 1)], [(nx, 1)])
    rng = np.random.default_rng(0)
    x_lb, x_ub, u_lb, u_ub = (np.clip(np.asarray(b, dtype=float).reshape(-1), -1.0, 1.0) for b in model.bounds())
    x, u = rng.uniform(x_lb, x_ub), rng.uniform(u_lb, u_ub)
    priors = np.array([p.prior for p in params])
    gap = float(np.max(np.abs(np.asarray(f(x, u, priors)) - np.asarray(model.discrete_dynamics()(x, u)))))
    if not gap <= 1e-9:
        raise ValueError(f"{name}.parametric_dynamics() at the priors differs from discrete_dynamics() by {gap:.3g} at a "
                         "random state: with its parameters at their priors the model must plan as without them.")  # fmt: skip
    n_obs, n_act = model.observation_function(1).nnz_in(0), model.action_function().nnz_out(0)
    _check_function(model, "identification_residual", (), [(n_obs, 1), (n_act, 1), (n_obs, 1), (n_p, 1)], [None])


REQUIRED_MEMBERS: tuple[str, ...] = (
    *PredictionModel.__annotations__, *(m for m in vars(PredictionModel) if not m.startswith("_"))
)
"""The names every prediction model gives (:class:`PredictionModel`)."""


def _as_parameter(owner: str, entry: Any) -> ModelParameter:
    if isinstance(entry, ModelParameter):
        return entry
    try:
        return ModelParameter(**dict(entry))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{owner}.model_parameters has the entry {entry!r}: {e} (give ModelParameter entries or "
                         "mappings of its fields name, prior, lower, upper and optionally scale).") from e


def model_name(model: Any) -> str:
    """The class name of a prediction model (of the model a view wraps), for messages."""
    return type(model.model if isinstance(model, ModelView) else model).__name__


class ModelView:
    """A prediction model with its optional members resolved: the model's own where it has one that is not ``None``,
    else the default that :class:`OptionalMembers` names. The MPC, the policy and DVMPC read a model through this view,
    so an optional member is looked up in this one place. Every other name passes through to the model.

    The numpy forms a model does not give are derived from its CasADi maps (built once per view and horizon); a model's
    own numpy forms are used where it gives them. A view pickles as its model, and compares and hashes as it.

    :param model: the prediction model (a view is unwrapped)
    """

    def __init__(self, model: Any) -> None:
        self.model = model.model if isinstance(model, ModelView) else model
        self._functions: dict[Any, ca.Function] = {}

    def __getattr__(self, name: str) -> Any:
        # Only reached for names the view does not define: the model's own members.
        if name.startswith("__") or name in ("model", "_functions"):
            raise AttributeError(name)
        return getattr(self.model, name)

    def __getstate__(self) -> dict[str, Any]:
        return {"model": self.model}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.model, self._functions = state["model"], {}

    def __eq__(self, other: object) -> bool:
        return self.model == (other.model if isinstance(other, ModelView) else other)

    def __hash__(self) -> int:
        return hash(self.model)

    def __repr__(self) -> str:
        return f"ModelView({self.model!r})"

    def _own(self, name: str) -> Any:
        return getattr(self.model, name, None)

    def has(self, name: str) -> bool:
        """True if the model gives the optional member ``name`` itself."""
        return self._own(name) is not None

    def require(self, names: tuple[str, ...], purpose: str) -> None:
        """Refuse a model without the optional members ``names`` that ``purpose`` needs, naming them.

        :raises TypeError: naming the missing members and what needs them
        """
        missing = [n for n in names if not self.has(n)]
        if missing:
            raise TypeError(f"{type(self.model).__name__} lacks {missing}, which {purpose} needs (optional members of "
                            "sb3_dvmpc.mpc.interface.OptionalMembers).")  # fmt: skip

    def _function(self, key: Any, build: Any) -> ca.Function:
        fn = self._functions.get(key)
        if fn is None:
            fn = self._functions[key] = build()
        return fn

    # ---- optional attributes ----------------------------------------------------------------------------------------

    @property
    def reward_is_differentiable(self) -> bool:
        own = self._own("reward_is_differentiable")
        return True if own is None else bool(own)

    @property
    def value_input_scale(self) -> tuple[float, ...] | None:
        return self._own("value_input_scale")

    @property
    def value_input_goal(self) -> tuple[float, ...] | None:
        return self._own("value_input_goal")

    @property
    def mirror_obs(self) -> Any:
        """The model's observation symmetry map, or ``None`` (no augmentation)."""
        return self._own("mirror_obs")

    @property
    def mirror_action(self) -> Any:
        """The model's action symmetry map, or ``None`` (actions kept)."""
        return self._own("mirror_action")

    @property
    def obs_dim(self) -> int:
        """Entries of an observation, as ``observation_function`` reads it."""
        return int(self._function(("obs", 1), lambda: self.model.observation_function(1)).nnz_in(0))

    @property
    def model_parameters(self) -> tuple[ModelParameter, ...]:
        """The model's identifiable parameters as :class:`ModelParameter` (none by default).

        :raises ValueError: naming an entry that is neither a ``ModelParameter`` nor a mapping of its fields
        """
        return tuple(_as_parameter(type(self.model).__name__, p) for p in self._own("model_parameters") or ())

    @property
    def parameter_priors(self) -> np.ndarray:
        """The parameters' priors ``(n_p,)``, the values the MPC plans with before identification."""
        return np.array([p.prior for p in self.model_parameters], dtype=float)

    # ---- optional maps ----------------------------------------------------------------------------------------------

    def parametric_dynamics(self) -> ca.Function:
        """``Function([x, u, p], [x_next])``, the shooting map the MPC is built on: the model's own if it declares
        parameters, else ``discrete_dynamics`` with an empty ``p (0,)``, so that one transcription serves both."""
        if self.model_parameters:
            return self._function("parametric", self.model.parametric_dynamics)
        return self._function("parametric", self._unparametric_dynamics)

    def _unparametric_dynamics(self) -> ca.Function:
        f = self.model.discrete_dynamics()
        x, u, p = ca.SX.sym("x", self.model.nx), ca.SX.sym("u", self.model.nu), ca.SX.sym("p", 0)
        return ca.Function("F", [x, u, p], [f(x, u)], ["x", "u", "p"], ["x_next"])


    def reward_residuals(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX | None:
        own = self._own("reward_residuals")
        return None if own is None else own(x, u, ref)

    def shift_function(self, n_states: int) -> ca.Function:
        own = self._own("shift_function")
        if own is not None:
            return own(n_states)
        x = ca.SX.sym("x", self.model.nx, n_states)
        obs_prev, obs_next = ca.SX.sym("obs_prev", self.obs_dim), ca.SX.sym("obs_next", self.obs_dim)
        return ca.Function("shift_state", [x, obs_prev, obs_next], [x], ["x", "obs_prev", "obs_next"], ["x_shifted"])

    def split_observation(self, obs: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        own = self._own("split_observation")
        if own is not None:
            return own(obs, horizon)
        fn = self._function(("obs", horizon), lambda: self.model.observation_function(horizon))
        obs = np.asarray(obs, dtype=float)
        if obs.shape != (fn.nnz_in(0),):
            raise ValueError(f"observation has shape {obs.shape}; expected ({fn.nnz_in(0)},).")
        x0, ref = fn(obs)
        return np.asarray(x0, dtype=float).reshape(-1), np.asarray(ref, dtype=float).reshape(self.model.nr, horizon + 1).T

    def action_from_plan(self, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        own = self._own("action_from_plan")
        if own is not None:
            return own(x0, u0)
        return np.asarray(self._function("action", self.model.action_function)(x0, u0), dtype=float).reshape(-1)

    def safe_action(self, x0: np.ndarray) -> np.ndarray:
        own = self._own("safe_action")
        if own is not None:
            return own(x0)
        _, _, u_lb, u_ub = (np.asarray(b, dtype=float).reshape(-1) for b in self.model.bounds())
        return self.action_from_plan(np.asarray(x0, dtype=float), np.clip(0.0, u_lb, u_ub))

    def value_input_from_obs(self, obs: Any) -> Any:
        own = self._own("value_input_from_obs")
        if own is not None:
            return own(obs)
        fn = self._function("value_obs", self._value_obs_function)
        is_tensor = not isinstance(obs, np.ndarray) and hasattr(obs, "detach")
        array = obs.detach().cpu().numpy() if is_tensor else np.asarray(obs)
        rows = array.reshape(-1, fn.nnz_in(0)).astype(np.float64)  # (B, obs_dim)
        out = np.asarray(fn(rows.T)).T.reshape(*array.shape[:-1], self.model.n_value)  # CasADi maps the columns
        if is_tensor:
            return obs.new_tensor(out)
        return out.astype(array.dtype) if np.issubdtype(array.dtype, np.floating) else out

    def _value_obs_function(self) -> ca.Function:
        obs_fn = self.model.observation_function(1)
        obs = ca.SX.sym("obs", obs_fn.nnz_in(0))
        x0, ref = obs_fn(obs)
        return ca.Function("value_input_from_obs", [obs], [self.model.value_input(x0, ref[:, 0])])

    def dynamics(self) -> ca.Function:
        own = self._own("dynamics")
        if own is None:
            raise NotImplementedError(f"{type(self.model).__name__} has no continuous dynamics() (an optional member).")
        return own()
