"""The DVMPC policy: an MPC actor planning with a learned value critic.

:class:`MpcPolicy` holds

* the critic ``V(s)``, a :class:`~sb3_dvmpc.mpc.value.ValueNet` over the prediction model's value input,
* its Polyak target ``V'(s)``, used for the n-step bootstrap,
* the actor, a :class:`~sb3_dvmpc.mpc.sqp.MpcSolver` whose CasADi functions take the critic's weights as a parameter
  vector: after a training step the new weights are passed in (:meth:`MpcPolicy.sync_mpc`), nothing is rebuilt.

The policy has no gradient through the actor: only the critic is trained (see :class:`~sb3_dvmpc.DVMPC`).
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

import casadi as ca
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule

from sb3_dvmpc.mpc.goal import derive_value_goal
from sb3_dvmpc.mpc.interface import ModelView, PredictionModel, check_prediction_model, model_name
from sb3_dvmpc.mpc.lqr import lqr_envelope
from sb3_dvmpc.mpc.result import MpcResult
from sb3_dvmpc.mpc.settings import MpcSettings
from sb3_dvmpc.mpc.sqp import MpcSolver
from sb3_dvmpc.mpc.value import ValueNet, ValueSpec

_MPC_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(MpcSettings))
DEFAULT_HORIZON: int = 5
"""The policy's MPC horizon unless ``horizon`` is given (at most the model's ``max_horizon``). It is shorter than
:class:`~sb3_dvmpc.mpc.settings.MpcSettings`' 20, the classical controllers' default: with a value that is right off
the data, the value carries what lies beyond the horizon, and five steps cost a quarter of twenty."""


_POLICY_KEYWORDS: tuple[str, ...] = (
    "mode", "net_arch", "activation", "value_output", "value_output_scale", "value_input_scale", "value_input_offset",
    "value_goal_peak", "value_architecture", "value_envelope", "value_lqr_weight", "optimizer_class", "optimizer_kwargs",
)  # fmt: skip


def _check_arguments(
    observation_space: spaces.Space, action_space: spaces.Space, model: PredictionModel | None, mpc_kwargs: dict[str, Any]
) -> None:
    """Refuse spaces, a model or MPC keywords that the policy cannot work with, naming what is allowed."""
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise ValueError(f"MpcPolicy needs a flat Box observation space, got {observation_space}.")
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"MpcPolicy needs a Box action space, got {action_space}.")
    if model is None:
        raise ValueError(
            "MpcPolicy needs a prediction model: pass policy_kwargs={'prediction_model': ...} or use an env with "
            "a prediction_model() method."
        )
    check_prediction_model(model)
    unknown = sorted(set(mpc_kwargs) - set(_MPC_FIELDS))
    if unknown:
        raise ValueError(
            f"Unknown MpcPolicy keyword(s) {unknown}. Allowed: the policy's own {list(_POLICY_KEYWORDS)} and the "
            f"MpcSettings fields {list(_MPC_FIELDS)}."
        )


NET_ARCH_FORMS = (
    "an int (one hidden layer), a list or tuple of ints >= 1 (the hidden widths, [] for an affine value), or "
    "SB3's dict form with the value net's key only, dict(vf=[...])"
)
"""What ``net_arch`` may be (the text of the error that refuses anything else)."""


def _is_width(w: Any) -> bool:
    return isinstance(w, (int, np.integer)) and not isinstance(w, (bool, np.bool_)) and w >= 1


def parse_net_arch(net_arch: Any) -> tuple[int, ...]:
    """The value net's hidden widths from ``net_arch``, or ``ValueError`` naming the bad value and the allowed forms.

    MpcPolicy has one network, the value ``V(s)``: the actor is the MPC, so there is no policy net (SB3's ``pi``), and
    the critic is a state value, SB3's ``vf`` (not a Q-function, ``qf``). SB3's ``dict(vf=[...])`` therefore means the
    same as ``[...]``; a dict with ``pi`` or ``qf`` is refused rather than read half. Strings are refused: ``"64"``
    would otherwise be read character by character (the zoo configs give lists, inside their evaluated
    ``policy_kwargs`` strings).
    """
    value = net_arch
    if isinstance(net_arch, dict):
        if set(net_arch) != {"vf"}:
            raise ValueError(
                f"MpcPolicy net_arch={net_arch!r}: MpcPolicy has only a value net V(s) (the actor is the MPC, and the "
                "critic is a state value, not a Q-function), so the only dict key is 'vf', e.g. dict(vf=[64, 64]); "
                f"allowed: {NET_ARCH_FORMS}."
            )
        value = net_arch["vf"]
    if _is_width(value):
        return (int(value),)
    if isinstance(value, (list, tuple)) and all(_is_width(w) for w in value):
        return tuple(int(w) for w in value)
    raise ValueError(f"MpcPolicy net_arch={net_arch!r} is invalid; allowed: {NET_ARCH_FORMS}.")


def _floats_or_model(given: Any, model: PredictionModel, attribute: str) -> tuple[float, ...] | None:
    """``given`` as floats, else the prediction model's optional ``attribute`` (a value-net hint), else ``None``."""
    values = given if given is not None else getattr(ModelView(model), attribute)
    return None if values is None else tuple(float(v) for v in values)


def _derived_goal(model: PredictionModel, scale: tuple[float, ...] | None) -> tuple[float, ...] | None:
    """The value's goal of a model that names none, from its reward (:mod:`sb3_dvmpc.mpc.goal`), with a warning that
    says what was derived, or that nothing could be (the value is then centred at the origin of its input)."""
    goal = derive_value_goal(model, None if scale is None else np.asarray(scale))
    name = model_name(model)
    if goal is None:
        warnings.warn(
            f"{name} names no value_input_goal and its goal cannot be derived from its reward (not differentiable): "
            "the value is centred at the origin of its input, and an untrained DMPC heads there. Give the model a "
            "value_input_goal, or the policy value_input_offset.",
            stacklevel=3,
        )
        return None
    warnings.warn(
        f"{name} names no value_input_goal: the value's goal is derived from the reward as its best steady state, "
        f"value input {tuple(round(g, 6) for g in goal)}. Give the model a value_input_goal, or the policy "
        "value_input_offset, to set it.",
        stacklevel=3,
    )
    return goal


def _checked_lqr_weight(weight: Any, goal: tuple[float, ...] | None) -> float:
    """``value_lqr_weight`` as a float, if it is a finite number >= 0 and (when > 0) the value has a goal."""
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not (np.isfinite(weight) and weight >= 0):
        raise ValueError(f"MpcPolicy value_lqr_weight={weight!r} is invalid: a finite number >= 0 (0: no LQR prior).")
    if weight > 0 and goal is None:
        raise ValueError(
            f"MpcPolicy value_lqr_weight={weight!r} needs the value's goal (the model's value_input_goal, one derived from "
            "its reward, or value_input_offset): the LQR prior is the cost-to-go at the goal."
        )
    return float(weight)


class MpcPolicy(BasePolicy):
    """An MPC actor with a learned value critic (the paper's TDMPC/DMPC actor, or the Naive/Expert baselines).

    :param observation_space: Observation space (a flat Box)
    :param action_space: Action space (a Box)
    :param lr_schedule: Learning rate schedule of the critic's optimizer
    :param prediction_model: The robot's nominal model (a :class:`~sb3_dvmpc.mpc.interface.PredictionModel`).
        :class:`~sb3_dvmpc.DVMPC` fills it from the env's ``prediction_model()`` method when it is not given.
    :param mode: Actor objective, one of ``"naive"``, ``"expert"``, ``"tdmpc"`` (reward stages, value terminal) or
        ``"dmpc"`` (value stages and terminal). Switchable after construction through :attr:`mode`.
    :param net_arch: Hidden layer widths of the value network: an int, a list or tuple of ints, or SB3's
        ``dict(vf=[...])`` (the policy's only net is the value; see :func:`parse_net_arch`)
    :param activation: Hidden activation of the value network, ``"tanh"`` or ``"softplus"`` (smooth: the SQP
        differentiates the value); ``None`` picks ``"softplus"`` for ``"icnn"`` (the only one it allows) and
        ``"tanh"`` for ``"mlp"``
    :param value_output: ``"nonpositive"`` (``V = -scale * softplus(z + q)``: for rewards that are all <= 0, so the
        value cannot promise more than zero where it extrapolates) or ``"linear"``
    :param value_output_scale: Fixed factor on the value's output, of the order of the returns' magnitude
    :param value_input_scale: Fixed per-entry scale of the value input (``None``: the prediction model's
        ``value_input_scale`` attribute if it has one, else ones)
    :param value_input_offset: Fixed per-entry centre of the value input, and of the envelope (``None``: the
        prediction model's ``value_input_goal`` attribute if it has one, else the goal derived from its reward, its
        best steady state (:mod:`sb3_dvmpc.mpc.goal`), with a warning; zeros where nothing can be derived). With the
        input-convex value the untrained value peaks there.
    :param value_goal_peak: Put the value's global maximum at ``value_input_offset`` by construction (``"icnn"``
        only; see :mod:`sb3_dvmpc.mpc.value`); ``None``: when the value is input-convex and has a goal (named by the
        model or derived from its reward).
        Where the value peaks is what DMPC steers to and what data pins down least: along the path the true value
        has a nearly flat ridge (ahead and slow is almost as good as on the reference), and a sparse reward's data
        say nothing about it until the robot happens into the box.
    :param value_architecture: ``"icnn"`` (the default: an input-convex network, so that ``V`` is concave in its
        input and the MPC cannot find a second, spurious maximum off the data) or ``"mlp"`` (the paper's network;
        with ``value_envelope=0`` and ``value_stage="lie"`` it reproduces the paper's DMPC). See
        :mod:`sb3_dvmpc.mpc.value`.
    :param value_envelope: Curvature ``kappa >= 0`` of the fixed quadratic envelope ``kappa / 2 * |(s - offset) /
        scale|^2`` inside the value's output, so that ``V`` falls at least quadratically far from the data and has a
        bounded maximiser; 0 switches it off. It is also the untrained value's shape: a quadratic in the scaled value
        input around the goal, already a usable cost for a short-horizon MPC (README, "Does it learn?", the untrained
        control)
    :param value_lqr_weight: Weight ``beta >= 0`` of the LQR prior in the envelope (:mod:`sb3_dvmpc.mpc.lqr`): the
        discounted LQR cost-to-go of the model linearised at the goal, ``beta delta^T P delta``, added to the envelope
        as a full matrix, so that the untrained value has the goal's couplings (the cart-pole's "cart under the pole"),
        which a short plan needs to keep an unstable goal. It needs a goal that is a model equilibrium and a
        differentiable reward; 0 (the default) switches it off.
    :param optimizer_class: The critic's optimizer (the weight decay is an explicit loss term, see ``DVMPC``)
    :param optimizer_kwargs: Extra keyword arguments of the optimizer, excluding the learning rate
    :param mpc_kwargs: Fields of :class:`~sb3_dvmpc.mpc.settings.MpcSettings` (``horizon``, ``qp_solver``,
        ``sqp_iterations``, ``mu``, ``gamma``, ``reward_weight``, ``value_stage``, ...), validated at construction.
        ``horizon`` defaults to :data:`DEFAULT_HORIZON` (5), ``gamma`` to the algorithm's discount when built by
        ``DVMPC``.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        prediction_model: PredictionModel | None = None,
        mode: str = "tdmpc",
        net_arch: int | tuple[int, ...] | list[int] | dict[str, list[int]] = (64, 64),
        activation: str | None = None,
        value_output: str = "nonpositive",
        value_output_scale: float = 1.0,
        value_input_scale: tuple[float, ...] | list[float] | None = None,
        value_input_offset: tuple[float, ...] | list[float] | None = None,
        value_goal_peak: bool | None = None,
        value_architecture: str = "icnn",
        value_envelope: float = 0.7,
        value_lqr_weight: float = 0.0,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        **mpc_kwargs: Any,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=False,
        )
        _check_arguments(observation_space, action_space, prediction_model, mpc_kwargs)
        self.prediction_model = prediction_model
        self._model = ModelView(prediction_model)  # the optional members resolved (sb3_dvmpc.mpc.interface)
        # The learned value carries what lies beyond a short horizon (README, the horizon study).
        self.mpc_kwargs = {"horizon": min(DEFAULT_HORIZON, int(prediction_model.max_horizon)), **mpc_kwargs}
        # MpcSettings validates the mode and the settings, MpcSolver the horizon against the model.
        self.settings = MpcSettings(**{**self.mpc_kwargs, "mode": mode})
        self.net_arch = parse_net_arch(net_arch)
        self.activation = activation if activation is not None else ("softplus" if value_architecture == "icnn" else "tanh")
        self.value_architecture = value_architecture
        self.value_envelope = float(value_envelope)
        self.value_output = value_output
        self.value_output_scale = float(value_output_scale)
        self.value_input_scale = _floats_or_model(value_input_scale, prediction_model, "value_input_scale")
        self.value_input_offset = _floats_or_model(value_input_offset, prediction_model, "value_input_goal")
        named = self.value_input_offset is not None
        if not named:
            self.value_input_offset = _derived_goal(self._model, self.value_input_scale)
        self.value_goal_derived = not named and self.value_input_offset is not None
        """True if the value's goal was derived from the reward (DVMPC then saves it, so that a load does not
        derive it again)."""
        if value_goal_peak is None:
            value_goal_peak = value_architecture == "icnn" and (named or self.value_input_offset is not None)
        self.value_goal_peak = bool(value_goal_peak)
        self.value_lqr_weight = _checked_lqr_weight(value_lqr_weight, self.value_input_offset)
        self.value_spec = self._value_spec()
        self.value_net = ValueNet(self.value_spec)
        self.value_target = ValueNet(self.value_spec)
        self.value_target.load_state_dict(self.value_net.state_dict())
        self.value_target.requires_grad_(False)
        self.optimizer = self.optimizer_class(self.value_net.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
        # The weights the MPC acts with (the MPC parameter order), saved with the policy: the critic's after every
        # update, unless DVMPC gates the updates; then the last accepted ones.
        self.register_buffer("actor_parameters", th.as_tensor(self.value_net.mpc_parameters()))
        # The model parameters the MPC plans with (the priors until DVMPC identifies them), saved with the policy.
        self.register_buffer("model_parameters", th.as_tensor(self._model.parameter_priors, dtype=th.float64))
        self.solver = MpcSolver(self._model, self.settings, self.value_spec)
        self._obs_low = np.asarray(observation_space.low, dtype=np.float64)
        self._obs_high = np.asarray(observation_space.high, dtype=np.float64)
        self._obs_bounded = bool(np.isfinite(self._obs_low).any() or np.isfinite(self._obs_high).any())
        self._warned_out_of_bounds = False
        self.n_out_of_bounds = 0
        """Observations (rows) given to :meth:`predict` so far that lay outside the observation space's bounds."""
        self.last_results: list[MpcResult] = []
        """The MPC's result (plan, status, solve time) for each row of the last :meth:`predict` call."""
        self.reset_mpc_stats()
        self.sync_mpc()

    def _value_spec(self) -> ValueSpec:
        return ValueSpec(
            n_in=int(self.prediction_model.n_value),
            net_arch=self.net_arch,
            activation=self.activation,
            output=self.value_output,
            input_scale=self.value_input_scale,
            input_offset=self.value_input_offset,
            goal_peak=self.value_goal_peak,
            output_scale=self.value_output_scale,
            architecture=self.value_architecture,
            envelope=self.value_envelope,
            envelope_matrix=self._lqr_envelope(),
        )

    def _lqr_envelope(self) -> np.ndarray | None:
        """The LQR prior's envelope matrix (:mod:`sb3_dvmpc.mpc.lqr`), or ``None`` when ``value_lqr_weight`` is 0."""
        if self.value_lqr_weight == 0:
            return None
        m = self._model
        scale = np.ones(m.n_value) if self.value_input_scale is None else np.asarray(self.value_input_scale)
        return lqr_envelope(m, np.asarray(self.value_input_offset), scale, self.settings.gamma, self.value_lqr_weight,
                            self.settings.input_weight)  # fmt: skip

    # ------------------------------------------------------------------ actor mode and weights
    @property
    def mode(self) -> str:
        """The actor's objective (``naive``, ``expert``, ``tdmpc`` or ``dmpc``); assigning it switches the MPC."""
        return self.solver.mode

    @mode.setter
    def mode(self, mode: str) -> None:
        # The solver validates the mode (and whether the model's reward allows it) before anything changes.
        self.solver.mode = mode
        self.settings = dataclasses.replace(self.settings, mode=mode)

    def set_mpc_settings(self, **changes: Any) -> None:
        """Change MPC settings after construction (e.g. ``reward_weight`` or ``sqp_iterations`` for evaluation).

        Unlike :attr:`mode`, this rebuilds the MPC (its CasADi functions are built again on the next step) and drops
        every warm start; the critic is kept. The changes are saved with the model.

        :param changes: :class:`~sb3_dvmpc.mpc.settings.MpcSettings` fields and their new values
        """
        unknown = sorted(set(changes) - set(_MPC_FIELDS))
        if unknown:
            raise ValueError(f"Unknown MPC setting(s) {unknown}; allowed: {list(_MPC_FIELDS)}.")
        mode = changes.pop("mode", self.mode)
        mpc_kwargs = {**self.mpc_kwargs, **changes}
        settings = MpcSettings(**{**mpc_kwargs, "mode": mode})
        self.solver = MpcSolver(self.prediction_model, settings, self.value_spec)
        self.solver.set_model_parameters(self.model_parameters.cpu().numpy())
        self.mpc_kwargs, self.settings = mpc_kwargs, settings
        self.sync_mpc()

    def clone(self, mode: str | None = None, **mpc_changes: Any) -> MpcPolicy:
        """A new policy with a copy of this critic (and its target) and its own MPC, for evaluation in another mode or
        with other MPC settings; it shares nothing with this policy, so evaluating it leaves training untouched. The
        copy's MPC acts with this policy's actor weights (:attr:`actor_parameters`): under DVMPC's gate those are the
        weights the gate took for the training mode, not the critic's latest.

        :param mode: the copy's actor mode (default: this policy's)
        :param mpc_changes: :class:`~sb3_dvmpc.mpc.settings.MpcSettings` fields that differ in the copy
        """
        unknown = sorted(set(mpc_changes) - set(_MPC_FIELDS) - {"mode"})
        if unknown:
            raise ValueError(f"Unknown MPC setting(s) {unknown}; allowed: {list(_MPC_FIELDS)}.")
        params = {**self._get_constructor_parameters(), **mpc_changes, "mode": mode or self.mode}
        with th.random.fork_rng(devices=[]):  # the new net's initialisation must not move torch's global generator
            policy = type(self)(**params)
        policy.load_state_dict(self.state_dict())
        return policy

    def sync_mpc(self) -> None:
        """Make the critic's current weights the actor's and pass them to the MPC (a parameter update, no rebuild).

        :raises FloatingPointError: if a weight is not finite; the actor and the MPC keep their previous weights.
        """
        self.set_actor_parameters(self.value_net.mpc_parameters())

    def set_actor_parameters(self, theta: np.ndarray) -> None:
        """Make ``theta`` (the MPC parameter order, :meth:`ValueNet.mpc_parameters`) the weights the MPC acts with.

        :raises FloatingPointError: if a weight is not finite; the actor and the MPC keep their previous weights.
        """
        theta = np.asarray(theta, dtype=np.float64)
        if not np.all(np.isfinite(theta)):
            raise FloatingPointError(
                f"The critic has {int(np.sum(~np.isfinite(theta)))} non-finite weights; they were not written into the "
                "MPC. Likely causes: a too large learning_rate, a too small beta (Jacobian penalty) or a gamma too "
                "close to 1 (the n-step targets grow as 1/(1-gamma)); lower learning_rate, raise beta or lower gamma."
            )
        self.solver.set_value_parameters(theta)
        self.actor_parameters.copy_(th.as_tensor(theta, dtype=self.actor_parameters.dtype))

    def set_model_parameters(self, params: np.ndarray) -> None:
        """Make ``params`` (the order of the prediction model's ``model_parameters``) the model parameters the MPC
        plans with, e.g. identified ones; a parameter update, no rebuild.

        :raises ValueError: if a value is not finite or outside its declared bounds; nothing changes then
        """
        self.solver.set_model_parameters(params)
        self.model_parameters.copy_(th.as_tensor(np.asarray(params, dtype=np.float64)))

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True, assign: bool = False) -> Any:  # type: ignore[override]
        """Load the critic, its target, the actor's weights and the model parameters, and pass them to the MPC (a
        state dict saved before the actor had weights of its own acts with its critic's, one saved before model
        parameters existed plans at the priors)."""
        state_dict = dict(state_dict)
        old = "actor_parameters" not in state_dict
        state_dict.setdefault("actor_parameters", self.actor_parameters)
        state_dict.setdefault("model_parameters", th.as_tensor(self._model.parameter_priors, dtype=th.float64))
        result = super().load_state_dict(state_dict, strict=strict, assign=assign)
        self.solver.set_model_parameters(self.model_parameters.cpu().numpy())
        if old:
            self.sync_mpc()
        else:
            self.set_actor_parameters(self.actor_parameters.cpu().numpy())
        return result

    def value_input(self, obs: th.Tensor | np.ndarray) -> th.Tensor | np.ndarray:
        """The critic's input ``(..., n_value)`` of observations ``(..., obs_dim)``."""
        return self._model.value_input_from_obs(obs)

    def predict_value(self, obs: np.ndarray | th.Tensor, target: bool = False) -> th.Tensor:
        """``V(s)`` (or the target's ``V'(s)``) of observations ``(..., obs_dim)``, as a tensor ``(...,)``.

        For reading the value (evaluation, plots, bootstraps): no autograd graph is kept, so the result does not
        require gradients and holds no memory of the net's activations. The critic's loss calls ``value_net`` itself.
        """
        obs_t = th.as_tensor(obs, dtype=th.float32, device=self.device)
        net = self.value_target if target else self.value_net
        with th.no_grad():
            return net(self.value_input(obs_t))

    def value_read_stages(self) -> tuple[int, ...]:
        """The plan's stages whose value the actor's objective reads: ``N`` in TDMPC (the terminal value), ``1..N`` in
        DMPC (every stage's value gain; ``V(x_0)`` is a constant), none in the classical modes."""
        n = self.settings.horizon
        return {"tdmpc": (n,), "dmpc": tuple(range(1, n + 1))}.get(self.mode, ())

    def planned_value_inputs(self, observations: np.ndarray) -> list[np.ndarray]:
        """The value inputs ``(len(value_read_stages()), n_value)`` of the last :meth:`predict`'s plans at the stages
        the objective reads, one array per solved row of ``observations (n_rows, obs_dim)`` (failed solves, whose plan is
        a fallback, give none): the states where the optimiser looks, for DVMPC's ``plan_conservatism``."""
        stages = list(self.value_read_stages())
        if not stages:
            return []
        if getattr(self, "_value_input_fn", None) is None:
            m = self.prediction_model
            x, r = ca.SX.sym("x", m.nx), ca.SX.sym("r", m.nr)
            self._value_input_fn = ca.Function("value_input", [x, r], [m.value_input(x, r)])
        obs = np.asarray(observations, dtype=np.float64).reshape(len(self.last_results), -1)
        out = []
        for row, result in zip(obs, self.last_results, strict=True):
            if result.success:
                _, ref = self._model.split_observation(row, self.settings.horizon)  # (N+1, nr)
                s = self._value_input_fn(result.x_plan[stages].T, np.asarray(ref)[stages].T)  # (n_value, K), broadcast
                out.append(np.asarray(s).T)
        return out

    # ------------------------------------------------------------------ acting
    def reset_mpc_stats(self) -> None:
        """Forget the solve statistics gathered since the last call (read them with :attr:`mpc_stats`)."""
        self._solve_times: list[float] = []
        self._iterations: list[int] = []
        self._failures = 0

    @property
    def mpc_stats(self) -> dict[str, float]:
        """Statistics of the MPC solves since :meth:`reset_mpc_stats`: median solve time in ms, mean SQP iterations,
        failures, number of solves."""
        n = len(self._solve_times)
        return {
            "solve_ms": float(np.median(self._solve_times) * 1e3) if n else float("nan"),
            "sqp_iterations": float(np.mean(self._iterations)) if n else float("nan"),
            "failures": float(self._failures),
            "solves": float(n),
        }

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """MPC action(s) for one observation ``(obs_dim,)`` or a batch ``(n_envs, obs_dim)``.

        Row ``i`` of a batch is solved with the warm start of env index ``i``; ``episode_start[i]`` drops it. The
        MPC is deterministic, so ``deterministic`` has no effect (exploration noise is added by ``DVMPC``).

        :return: the actions, clipped to the action space, and ``state`` unchanged
        """
        del deterministic
        if isinstance(observation, dict):
            raise ValueError("MpcPolicy does not support Dict observations.")
        obs = np.asarray(observation, dtype=np.float64)
        obs_dim = self.observation_space.shape[0]  # type: ignore[index]
        vectorized = obs.ndim == 2
        if obs.shape[-1] != obs_dim or obs.ndim not in (1, 2):
            raise ValueError(f"Observation of shape {obs.shape}; expected ({obs_dim},) or (n_envs, {obs_dim}).")
        batch = obs.reshape(-1, obs_dim)
        if self._obs_bounded:
            self._check_bounds(batch)
        starts = np.zeros(len(batch), dtype=bool) if episode_start is None else np.asarray(episode_start, dtype=bool)
        starts = np.broadcast_to(starts.reshape(-1), (len(batch),))
        actions = np.empty((len(batch), *self.action_space.shape), dtype=np.float32)  # type: ignore[misc]
        self.last_results = []
        for i, row in enumerate(batch):
            result = self.solver.step(row, env_index=i, episode_start=bool(starts[i]))
            self.last_results.append(result)
            self._solve_times.append(float(result.solve_time))
            self._iterations.append(int(result.iterations))
            self._failures += int(not result.success)
            actions[i] = result.action
        actions = np.clip(actions, self.action_space.low, self.action_space.high)  # type: ignore[attr-defined]
        return (actions if vectorized else actions[0]), state

    def _check_bounds(self, batch: np.ndarray) -> None:
        """Count the rows of ``batch (n, obs_dim)`` outside the observation space, and warn about the first such one
        (once per policy): the MPC plans from them as they are, where a far-off observation makes the QP fail
        (``qp_inaccurate``) and the step fall back to a safe action, which says nothing of the cause."""
        out = (batch < self._obs_low) | (batch > self._obs_high)
        if not out.any():
            return
        rows = out.any(axis=1)
        self.n_out_of_bounds += int(rows.sum())
        if self._warned_out_of_bounds:
            return
        self._warned_out_of_bounds = True
        row = int(np.argmax(rows))
        entries = np.flatnonzero(out[row])
        shown = "; ".join(
            f"entry {j}: {batch[row, j]:.6g} not in [{self._obs_low[j]:.6g}, {self._obs_high[j]:.6g}]" for j in entries[:5]
        )
        more = f"; and {len(entries) - 5} more" if len(entries) > 5 else ""
        warnings.warn(
            f"MpcPolicy got an observation outside its observation space ({shown}{more}). The MPC plans from it as it is; "
            "far outside, its QP may fail (qp_inaccurate) and the step act safely. Warned once per policy; DVMPC logs the "
            "count as mpc/obs_out_of_bounds.",
            UserWarning,
            stacklevel=3,
        )

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        assert isinstance(observation, th.Tensor)
        actions, _ = self.predict(observation.detach().cpu().numpy(), deterministic=deterministic)
        return th.as_tensor(actions, device=self.device)

    def reset(self, env_index: int | None = None) -> None:
        """Drop the MPC's warm start of one env index, or of all (``None``)."""
        self.solver.reset(env_index)

    def set_training_mode(self, mode: bool) -> None:
        """Put the critic in train or eval mode (it has no dropout or batch norm: kept for SB3's protocol)."""
        self.value_net.train(mode)
        self.training = mode

    # ------------------------------------------------------------------ saving
    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.pop("normalize_images", None)  # no images here; not a constructor argument
        # Every policy keyword is an attribute of the same name (mode included: the current one).
        data.update({name: getattr(self, name) for name in _POLICY_KEYWORDS})
        data.update(prediction_model=self.prediction_model, lr_schedule=self._dummy_schedule, **self.mpc_kwargs)
        return data
