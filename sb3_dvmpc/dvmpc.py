"""Deep Value MPC (Karnchanachari et al., "Practical Reinforcement Learning For MPC", L4DC 2020) for SB3."""

from __future__ import annotations

import dataclasses
import io
import pathlib
import warnings
from collections import deque
from collections.abc import Iterable
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import polyak_update, safe_mean

from sb3_dvmpc.buffers import PlanStateBuffer, SymmetricNStepReplayBuffer
from sb3_dvmpc.evaluation import StepData
from sb3_dvmpc.gate import ActorGate
from sb3_dvmpc.identification import FIT_STATUSES, ParameterIdentifier
from sb3_dvmpc.mpc.interface import ModelView, check_prediction_model
from sb3_dvmpc.policies import MpcPolicy

SelfDVMPC = TypeVar("SelfDVMPC", bound="DVMPC")

DEFAULT_TIMESTEPS: int = 3_000
"""The budget of ``learn()`` without an argument: the paper's real robot learned from about 3,000 samples."""

LOAD_PREDICTION_MODELS: tuple[str, ...] = ("check", "saved", "env")
"""What :meth:`DVMPC.load` may do when the env's prediction model differs from the saved one."""

_DIVERGENCE_HINT = (
    "Likely causes: a too large learning_rate, a too small beta (Jacobian penalty) or weight_decay, or a gamma too "
    "close to 1 (n-step targets grow as 1/(1-gamma)). Knobs: lower learning_rate, raise beta, lower gamma, lower tau."
)


def _same_model(a: Any, b: Any) -> bool:
    """Whether two prediction models are the same: by their ``==`` if their class defines one, else by class."""
    if type(a).__eq__ is object.__eq__ and type(b).__eq__ is object.__eq__:
        return type(a) is type(b)
    return bool(a == b)


def _differing_fields(a: Any, b: Any) -> str:
    """``"name: a's vs b's"`` for the instance attributes in which two models of one class differ (``""`` if none)."""
    if type(a) is not type(b):
        return f"class: {type(a).__name__} vs {type(b).__name__}"
    va, vb = getattr(a, "__dict__", {}), getattr(b, "__dict__", {})
    names = [k for k in sorted(set(va) | set(vb)) if va.get(k) != vb.get(k)]
    return ", ".join(f"{k}: {va.get(k)!r} vs {vb.get(k)!r}" for k in names)


def _count(bad: np.ndarray | th.Tensor) -> str:
    """``"1 non-finite entry"``, ``"n non-finite entries"``."""
    n = int(bad.sum())
    return f"{n} non-finite {'entry' if n == 1 else 'entries'}"


def _entries(values: np.ndarray, envs: list[int], at_most: int = 5) -> str:
    """``env i, entry j: value`` of the first ``at_most`` non-finite entries of ``values (n_rows, n)``, whose rows are
    the envs ``envs``."""
    bad = np.argwhere(~np.isfinite(values))
    entry = (lambda j: f", entry {j}") if values.shape[1] > 1 else (lambda j: "")
    shown = [f"env {envs[i]}{entry(j)}: {values[i, j]}" for i, j in bad[:at_most]]
    return "; ".join(shown) + ("; ..." if len(bad) > at_most else "")


class DVMPC(OffPolicyAlgorithm):
    """Deep Value MPC: an MPC actor (TDMPC or DMPC) with a learned value critic, the paper's Algorithm 1.

    Every env step is taken by the MPC, from the first step on (no uniform random warm-up: the model knowledge is
    what makes the method sample-efficient); ``action_noise`` adds optional exploration. Every ``train_freq`` steps
    the critic takes ``gradient_steps`` Adam steps on

    ``mean((R_n - V(s))^2) + beta * mean(||dV/ds||^2) + weight_decay * ||theta||^2``
    (+ the optional off-data prior, see ``value_prior_weight``),

    where ``R_n`` is the n-step return of SB3's n-step buffer bootstrapped from the Polyak target
    ``V'``: ``R_n = sum_i gamma^i r_i + gamma^k (1 - terminated) V'(s_k)`` (paper eq. 4). The target is then
    Polyak-averaged and the new weights are passed to the MPC's CasADi parameters.

    By default the replay buffer is a :class:`~sb3_dvmpc.buffers.SymmetricNStepReplayBuffer` that mirrors every batch
    with the prediction model's ``mirror_obs``/``mirror_action`` maps when it has them (the paper's data augmentation).

    :param policy: The policy model to use (``"MpcPolicy"``)
    :param env: The environment to learn from (if registered in Gym, can be str). Its ``prediction_model()`` method
        supplies the MPC's model unless ``policy_kwargs["prediction_model"]`` is given.
    :param learning_rate: Learning rate of the critic's Adam optimizer; it can be a function of the current progress
        remaining (from 1 to 0)
    :param buffer_size: Size of the replay buffer
    :param learning_starts: How many env steps to collect (with the MPC) before the first critic update
    :param batch_size: Minibatch size of each gradient step, before mirror augmentation (which doubles it)
    :param tau: The Polyak coefficient of the target critic update (1: hard copy)
    :param gamma: The discount factor, used by the n-step targets and, by default, by the MPC (``gamma^N`` weighs its
        terminal value)
    :param train_freq: Update the critic every ``train_freq`` steps (the paper's Z). Alternatively pass a tuple of
        frequency and unit like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps after each rollout (see ``train_freq``); ``-1`` does as many
        gradient steps as env steps were taken.
    :param n_steps: Number of rewards in each bootstrapped target (the paper's n); uses SB3's n-step replay
    :param beta: Weight of the Jacobian penalty ``mean(||dV/ds||^2)`` (the paper's gradient regularisation): it keeps
        the value's slopes, which the MPC follows, from growing where the targets are noisy
    :param weight_decay: Weight lambda of the explicit L2 term ``||theta||^2`` in the loss (the paper's lambda)
    :param value_prior_weight: Weight of an off-data pessimism term (not in the paper): ``B`` uniform points ``s_off``
        in the batch's bounding box of value inputs (see ``value_prior_margin``) are pulled towards the batch's
        lowest n-step target, ``mean((V(s_off) - min R_n)^2)``. Where replay data is dense the TD term outweighs
        them; off the data V falls towards the worst return, so that a DMPC actor, which plans on the value alone, is
        not drawn to where the net merely extrapolates. 0 (the default) switches it off: the default input-convex
        value with its envelope already falls off the data by construction.
    :param value_prior_margin: How far the prior's box extends beyond the batch's inputs, as a fraction of their range
        in every input dimension, >= 0
    :param plan_conservatism: Weight ``alpha >= 0`` of a conservative term at the planner's own states (not in the
        paper; CQL's idea, with the SQP's plans in place of a policy's actions, as COMBO uses model roll-outs):
        ``alpha * std(R_n) * (mean V(s_plan) - mean V(s))``, where ``s_plan`` are value inputs of recent plans at the
        stages the actor's objective reads (:class:`~sb3_dvmpc.buffers.PlanStateBuffer`) and ``s`` the batch's. It
        pushes V down where the optimiser goes and up on the data; where the plans stay on the data the two cancel.
        The return spread makes ``alpha`` scale-free: at a plan state the data do not reach, V settles about
        ``alpha / 2`` target spreads below what the TD fit alone would give. 0 (the default) switches it off.
    :param mirror: Augment the replay samples with the prediction model's symmetry maps (only used when
        ``replay_buffer_class`` is ``None``; no effect if the model has no ``mirror_obs``)
    :param gate_every: Gate the actor's updates (see :mod:`sb3_dvmpc.gate`), on by default: at each gate the
        critic's weights are tried on ``gate_episodes`` fixed starts of ``gate_env`` against the weights the MPC acts
        with, and taken only if their mean return is no worse than the best accepted one; between gates the MPC keeps
        its weights while the critic learns. The gates come ``gate_first`` env steps apart at first, the interval
        doubling up to this many. 0 passes the critic's weights to the MPC after every update, the paper's algorithm.
        A training env that cannot be copied (no ``gymnasium`` spec) and no ``gate_env`` switch the gate off with a
        warning.
    :param gate_first: Env steps to the first gate (>= 1). An early gate lets the MPC take what the first data teach
        (a value can improve on its prior within the first thousand steps); the doubling then spends the gate's
        episodes where the critic has had more data to change.
    :param gate_episodes: Episodes of each gate evaluation. Few starts cannot tell a controller that fails on some
        starts from one that never fails.
    :param gate_tolerance: How far a candidate's mean return may fall below the best accepted one, as a fraction of
        its magnitude (>= 0)
    :param gate_confirm_episodes: Episodes of a confirmation that a candidate which passes the gate's fixed starts
        must pass too, from fresh starts against the incumbent (0: none; see :mod:`sb3_dvmpc.gate`). It guards
        against candidates chosen for the fixed starts (the winner's curse of a sample reused at every gate), and
        costs episodes only when a candidate passes.
    :param gate_to_replay: Store the gate's episodes in the replay buffer, so that the critic learns from its own
        candidate's plans (refused ones included) and not from the incumbent's data alone (see :mod:`sb3_dvmpc.gate`).
        They stay counted apart from the training steps. A training run with more than one env keeps them out (a
        warning at construction), since the buffer's rows hold one step of every env.
    :param gate_env: The env the gate drives (a fresh one, never the training env); ``None`` makes one with
        ``gymnasium.make`` from the training env's spec
    :param identify: Identify the prediction model's declared ``model_parameters`` (e.g. an actuator lag) from the
        replay and plan with them (:mod:`sb3_dvmpc.identification`); on by default where the model declares any, and
        without effect where it declares none. ``False`` plans at the priors throughout (the paper's setting).
    :param identify_every: Env steps between identification updates (>= 1)
    :param identify_batch_size: One-step transitions each update fits, drawn from the replay (>= 1)
    :param identify_kwargs: Keyword arguments of :class:`~sb3_dvmpc.identification.ParameterIdentifier` (the prior's
        weight, the cap per update, the robust loss's threshold, the excitation threshold, ...)
    :param torch_threads: CPU threads torch may use during ``learn()`` (restored afterwards). The critic is tiny, so
        a second thread adds synchronisation and no speed, and competes with the MPC and other processes for the
        cores; ``None`` keeps torch's setting.
    :param action_noise: The action noise type (None by default), added to the MPC's action and clipped to the
        action space; cf. ``stable_baselines3.common.noise``
    :param replay_buffer_class: Replay buffer class to use. If ``None``, :class:`SymmetricNStepReplayBuffer`.
        Subclasses of ``NStepReplayBuffer`` get ``n_steps`` and ``gamma`` unless ``replay_buffer_kwargs`` sets them.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation (e.g. ``mirror_obs`` as a
        ``"module:function"`` string)
    :param stats_window_size: Window size for the rollout logging (episode reward, length, tracking RMSE)
    :param tensorboard_log: The log location for tensorboard (if None, no logging)
    :param policy_kwargs: Additional arguments to be passed to the policy on creation: ``mode`` (default ``"tdmpc"``,
        or ``"dmpc"`` when the prediction model's reward is not differentiable, e.g. the sparse reward), the value net's
        ``net_arch``/``activation``/``value_output``, and any :class:`~sb3_dvmpc.mpc.settings.MpcSettings` field
        (``horizon``, ``qp_solver``, ``sqp_iterations``, ``mu``, ``reward_weight``, ...). See :class:`MpcPolicy`.
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) of the critic. The MPC always runs on the CPU.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MpcPolicy": MpcPolicy}
    policy: MpcPolicy
    replay_buffer: ReplayBuffer

    tracking_error_key: ClassVar[str] = "tracking_error"
    """The ``info`` entry (a scalar or a vector) whose per-episode RMS is logged as ``rollout/tracking_rmse``."""

    def __init__(
        self,
        policy: str | type[MpcPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 100_000,
        learning_starts: int = 100,
        batch_size: int = 128,
        tau: float = 0.005,
        gamma: float = 0.98,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        n_steps: int = 10,
        beta: float = 0.1,
        weight_decay: float = 1e-5,
        value_prior_weight: float = 0.0,
        value_prior_margin: float = 0.5,
        plan_conservatism: float = 0.0,
        mirror: bool = True,
        gate_every: int = 4000,
        gate_first: int = 1000,
        gate_episodes: int = 10,
        gate_tolerance: float = 0.0,
        gate_confirm_episodes: int = 10,
        gate_to_replay: bool = True,
        gate_env: gym.Env | None = None,
        identify: bool = True,
        identify_every: int = 250,
        identify_batch_size: int = 1024,
        identify_kwargs: dict[str, Any] | None = None,
        torch_threads: int | None = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        # _setup_model fills in the prediction model, gamma and mode: work on a copy so that the caller's dict (reused
        # for a second model, or written to RL Zoo's config.yml) stays as given.
        policy_kwargs = None if policy_kwargs is None else dict(policy_kwargs)
        super().__init__(
            policy, env, learning_rate, buffer_size, learning_starts, batch_size, tau, gamma, train_freq, gradient_steps,
            action_noise, replay_buffer_class=replay_buffer_class, replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=False, n_steps=n_steps, policy_kwargs=policy_kwargs, stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log, verbose=verbose, device=device, seed=seed, sde_support=False,
            supported_action_spaces=(spaces.Box,), support_multi_env=True,
        )  # fmt: skip
        self._check_arguments(locals())
        self.beta = float(beta)
        self.weight_decay = float(weight_decay)
        self.value_prior_weight = float(value_prior_weight)
        self.value_prior_margin = float(value_prior_margin)
        self.plan_conservatism = float(plan_conservatism)
        self.mirror = bool(mirror)
        self.gate_every, self.gate_episodes, self.gate_tolerance = int(gate_every), int(gate_episodes), float(gate_tolerance)
        self.gate_first, self.gate_confirm_episodes = int(gate_first), int(gate_confirm_episodes)
        self.gate_to_replay = bool(gate_to_replay)
        self.gate_env = gate_env
        self.gate: ActorGate | None = None
        """The gate's state (its measured returns, decisions and env steps) once it has run."""
        self.identify, self.identify_every = bool(identify), int(identify_every)
        self.identify_batch_size, self.identify_kwargs = int(identify_batch_size), dict(identify_kwargs or {})
        self.identifier: ParameterIdentifier | None = None
        """The model's parameter fit (rebuilt, not saved), or None where nothing is identified."""
        self.identification_counts: dict[str, int] = dict.fromkeys(FIT_STATUSES, 0)
        """Identification updates so far by how they ended (:data:`~sb3_dvmpc.identification.FIT_STATUSES`)."""
        self._last_identified = 0
        self.torch_threads = torch_threads
        if _init_setup_model:
            self._setup_model()

    @staticmethod
    def _check_arguments(args: dict[str, Any]) -> None:
        """Refuse bad constructor arguments by name, before anything is built."""
        gamma, tau, n_steps, batch_size = args["gamma"], args["tau"], args["n_steps"], args["batch_size"]
        threads = args["torch_threads"]
        checks = {
            "gamma": 0.0 < gamma <= 1.0,
            "tau": 0.0 < tau <= 1.0,
            "n_steps": isinstance(n_steps, int) and n_steps >= 1,
            "beta": args["beta"] >= 0.0,
            "weight_decay": args["weight_decay"] >= 0.0,
            "value_prior_weight": args["value_prior_weight"] >= 0.0,
            "value_prior_margin": args["value_prior_margin"] >= 0.0,
            "plan_conservatism": args["plan_conservatism"] >= 0.0,
            "batch_size": isinstance(batch_size, int) and batch_size >= 1,
            "learning_starts": isinstance(args["learning_starts"], int) and args["learning_starts"] >= 0,
            "torch_threads": threads is None or (isinstance(threads, int) and threads >= 1),
            "gate_every": isinstance(args["gate_every"], int) and args["gate_every"] >= 0,
            "gate_first": isinstance(args["gate_first"], int) and args["gate_first"] >= 1,
            "gate_episodes": isinstance(args["gate_episodes"], int) and args["gate_episodes"] >= 1,
            "gate_tolerance": args["gate_tolerance"] >= 0.0,
            "gate_confirm_episodes": isinstance(args["gate_confirm_episodes"], int) and args["gate_confirm_episodes"] >= 0,
            "identify_every": isinstance(args["identify_every"], int) and args["identify_every"] >= 1,
            "identify_batch_size": isinstance(args["identify_batch_size"], int) and args["identify_batch_size"] >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(
                    f"DVMPC {name}={args[name]!r} is invalid: gamma and tau in (0, 1], n_steps and batch_size "
                    "ints >= 1, beta, weight_decay, value_prior_weight, value_prior_margin, plan_conservatism and "
                    "gate_tolerance >= 0, learning_starts, gate_every and gate_confirm_episodes ints >= 0, gate_first, "
                    "gate_episodes, identify_every and identify_batch_size ints >= 1, torch_threads None or an int >= 1."
                )

    # ------------------------------------------------------------------ set-up
    def _setup_model(self) -> None:
        # What DVMPC adds to SB3's set-up: the prediction model and the MPC's discount and mode in the policy's
        # arguments, and the symmetric n-step replay buffer; then SB3's own builds the buffer, the policy and the rest.
        choice = self.__dict__.pop("_load_prediction_model", None)  # set by load() only
        if choice is not None and self.env is not None:
            self._reconcile_prediction_model(choice)
        self._complete_policy_kwargs()
        if self.replay_buffer_class is None:
            self.replay_buffer_class = SymmetricNStepReplayBuffer
            model = ModelView(self.policy_kwargs["prediction_model"])
            defaults: dict[str, Any] = {"n_steps": self.n_steps, "gamma": self.gamma}
            if self.mirror and model.mirror_obs is not None:
                defaults["mirror_obs"] = model.mirror_obs
                defaults["mirror_action"] = model.mirror_action
            self.replay_buffer_kwargs = {**defaults, **self.replay_buffer_kwargs}
        elif issubclass(self.replay_buffer_class, NStepReplayBuffer):
            self.replay_buffer_kwargs = {"n_steps": self.n_steps, "gamma": self.gamma, **self.replay_buffer_kwargs}
        with warnings.catch_warnings():
            # SB3 warns that n_steps is ignored with a given buffer class: DVMPC has passed it to the buffer itself.
            warnings.filterwarnings("ignore", message=r"`n_steps=.*` is ignored because a custom `replay_buffer_class`")
            super()._setup_model()
        self._create_aliases()
        self._ep_sq_error: np.ndarray = np.zeros(self.n_envs)
        self._ep_steps: np.ndarray = np.zeros(self.n_envs, dtype=int)
        self._tracking_rmse_buffer: deque[float] = deque(maxlen=self._stats_window_size)
        self.plan_states = PlanStateBuffer(self.buffer_size, int(self.policy.prediction_model.n_value))
        self._plan_rng = np.random.default_rng(self.seed)
        self._warned_positive_reward = False
        self._check_gate_env()
        self._setup_identifier()

    def _setup_identifier(self) -> None:
        """The parameter fit, where identification is on and the model declares parameters (its arguments checked here,
        at construction)."""
        model = ModelView(self.policy.prediction_model)
        wanted = self.identify and bool(model.model_parameters)
        self.identifier = ParameterIdentifier(model, **self.identify_kwargs) if wanted else None

    def _check_gate_env(self) -> None:
        """A gate needs an env to drive: ``gate_env``, or a copy of the training env made from its spec. Without
        either the gate is switched off with a warning rather than failing at the first gate (it is on by default,
        and a user's own env need not be registered)."""
        if self.gate_every > 0 and self.gate_env is None and self.env is not None and self._training_env_spec() is None:
            warnings.warn(
                f"DVMPC: the actor gate (gate_every={self.gate_every}) is off: it makes its env as a copy of the training "
                "env with gymnasium.make, and this env has no spec. Pass gate_env=<a fresh env> to gate, or gate_every=0 "
                "to train ungated without this warning.",
                stacklevel=3,
            )
            self.gate_every = 0
        if self.gate_every > 0 and self.gate_to_replay and self.env is not None and self.n_envs != 1:
            warnings.warn(f"DVMPC gate_to_replay: the gate's episodes are not stored with {self.n_envs} training envs "
                          "(the buffer's rows hold one step of every env).", stacklevel=3)  # fmt: skip

    def _reconcile_prediction_model(self, choice: str) -> None:
        """At load with an env: keep the saved prediction model if the env's is the same; otherwise do what ``choice``
        says (``load``'s ``prediction_model``), and refuse by default, naming both."""
        saved = self.policy_kwargs["prediction_model"]
        try:
            given = self.env.env_method("prediction_model")[0]
        except AttributeError:
            return  # an env without a model of its own: the saved one is the only one
        if choice == "saved" or _same_model(saved, given):
            return
        if choice == "env":
            self.policy_kwargs["prediction_model"] = given
            self._drop_reward_from_mode(given)
            return
        spec = self.env.get_attr("spec")[0]
        differ = _differing_fields(saved, given)
        raise ValueError(
            f"DVMPC.load: the env{f' ({spec.id})' if spec is not None else ''} has another prediction model than the saved "
            f"one{f' (they differ in {differ})' if differ else ''}. Saved: {saved!r}. The env's: {given!r}. Training on "
            "would fit the critic to this env's rewards while the MPC plans with the saved model. Pass "
            "prediction_model='saved' to keep the saved model (a deliberate model mismatch, say), or "
            "prediction_model='env' to plan with the env's from now on (the critic's weights are kept)."
        )

    def _drop_reward_from_mode(self, model: Any) -> None:
        """A loaded mode that puts the reward into the cost, for a model whose reward is not differentiable, becomes
        DMPC without the reward term (the mode DVMPC picks for such a model), with a warning."""
        kwargs = self.policy_kwargs
        mode, weight = kwargs.get("mode", "tdmpc"), kwargs.get("reward_weight", 0.0)
        if ModelView(model).reward_is_differentiable or (mode == "dmpc" and weight == 0) or mode == "expert":
            return
        warnings.warn(
            f"DVMPC.load: the saved mode {mode!r} (reward_weight={weight}) puts the reward into the cost, but the env's "
            "prediction model's reward is not differentiable; the loaded policy plans in mode 'dmpc' with reward_weight=0.",
            UserWarning,
            stacklevel=6,  # the caller of DVMPC.load (through SB3's load, _setup_model and the reconciliation)
        )
        kwargs["mode"], kwargs["reward_weight"] = "dmpc", 0.0

    def _create_aliases(self) -> None:
        # As SAC's actor/critic aliases: the critic and its target are the policy's modules, saved through the policy.
        self.critic = self.policy.value_net
        self.critic_target = self.policy.value_target

    def _complete_policy_kwargs(self) -> None:
        """Fill in the policy's prediction model (from the env), and the MPC's discount and mode unless given."""
        if self.policy_kwargs.get("prediction_model") is None:
            if self.env is None:
                raise ValueError(
                    "DVMPC needs a prediction model: give an env with a prediction_model() method, or "
                    "policy_kwargs={'prediction_model': ...}."
                )
            try:
                self.policy_kwargs["prediction_model"] = self.env.env_method("prediction_model")[0]
            except AttributeError as e:
                raise ValueError(
                    "The env has no prediction_model() method: pass policy_kwargs={'prediction_model': ...}."
                ) from e
        # The MPC discounts with the algorithm's gamma unless told otherwise.
        self.policy_kwargs.setdefault("gamma", self.gamma)
        model = self.policy_kwargs["prediction_model"]
        check_prediction_model(model)  # before its members are read here: a missing one is named, not an AttributeError
        # TDMPC needs the reward in its cost; a sparse (non-differentiable) reward leaves DMPC, the paper's choice.
        self.policy_kwargs.setdefault("mode", "tdmpc" if ModelView(model).reward_is_differentiable else "dmpc")

    # ------------------------------------------------------------------ acting
    def _sample_action(
        self,
        learning_starts: int,
        action_noise: ActionNoise | None = None,
        n_envs: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        # Always the MPC, also before learning_starts: SB3's uniform random warm-up would waste the model knowledge.
        del learning_starts, n_envs
        assert self._last_obs is not None, "self._last_obs was not set"
        unscaled_action, _ = self.policy.predict(self._last_obs, episode_start=self._last_episode_starts)
        if self.plan_conservatism > 0:
            for s_plan in self.policy.planned_value_inputs(self._last_obs):  # (K, n_value) per solved row
                self.plan_states.add(s_plan[self._plan_rng.integers(len(s_plan))])
        scaled_action = self.policy.scale_action(unscaled_action)
        if action_noise is not None:
            scaled_action = np.clip(scaled_action + action_noise(), -1, 1)
        return self.policy.unscale_action(scaled_action), scaled_action

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        self._check_transition(new_obs, reward, dones, infos)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        # SB3's off-policy loop does not track episode starts; the MPC needs them to drop its warm start.
        self._last_episode_starts = np.asarray(dones, dtype=bool).copy()

    def _check_transition(
        self, new_obs: np.ndarray | dict[str, np.ndarray], reward: np.ndarray, dones: np.ndarray, infos: list[dict[str, Any]]
    ) -> None:
        """Refuse a step whose observation or reward is not finite, before it reaches the buffer (and the loss, whose
        non-finite value would otherwise be blamed on the learning rate); warn once about a positive reward that the
        value's output cannot fit."""
        n_envs = len(dones)
        envs = list(range(n_envs))
        parts = {
            "reward": (np.asarray(reward, dtype=np.float64).reshape(n_envs, 1), envs),
            "next observation": (np.asarray(new_obs, dtype=np.float64).reshape(n_envs, -1), envs),
        }
        for i, done in enumerate(dones):
            if done and infos[i].get("terminal_observation") is not None:
                parts["terminal observation"] = (np.asarray(infos[i]["terminal_observation"], dtype=np.float64)[None], [i])
        for what, (values, rows) in parts.items():
            bad = ~np.isfinite(values)
            if bad.any():
                raise ValueError(
                    f"The env produced {_count(bad)} (NaN or inf) in its {what} at env step {self.num_timesteps} "
                    f"({_entries(values, rows)}). DVMPC stores what env.step() returns and cannot learn from such values; "
                    "make the env's observations and rewards finite."
                )
        self._warn_positive_reward(parts["reward"][0], "stored")

    def _check_batch(self, data: ReplayBufferSamples) -> None:
        """Refuse a replay batch with non-finite observations or rewards before any loss is computed: they came from
        the env (or from whatever filled the buffer), not from the critic's settings."""
        parts = {"observation": data.observations, "next observation": data.next_observations, "reward": data.rewards}
        # On the hot path only the finiteness test; the per-part masks and counts only once something is wrong.
        finite = all(bool(th.isfinite(values).all()) for values in parts.values())
        for what, values in parts.items() if not finite else ():
            bad = ~th.isfinite(values)
            if bad.any():
                raise ValueError(
                    f"The replay batch of update {self._n_updates} holds {_count(bad)} (NaN or inf) in "
                    f"its {what}s (of {values.numel()}): the env produced them (the buffer holds what env.step() "
                    "returned), not the learning rate, beta or gamma; make the env's observations and rewards finite."
                )
        if not self._warned_positive_reward:  # no host copy of the rewards once the warning is given
            self._warn_positive_reward(data.rewards.detach().cpu().numpy(), "sampled")

    def _warn_positive_reward(self, rewards: np.ndarray, how: str) -> None:
        # Once per model: the first positive reward says what is wrong; more of them say nothing new.
        if self._warned_positive_reward or self.policy.value_output != "nonpositive" or not np.any(rewards > 0):
            return
        self._warned_positive_reward = True
        warnings.warn(
            f"DVMPC {how} the reward {float(np.max(rewards)):g} > 0, but the value's output is 'nonpositive' (V <= 0, "
            "made for rewards <= 0), so returns above 0 are fitted wrong. Pass policy_kwargs={'value_output': 'linear'} "
            "for rewards of either sign, or shift the env's rewards to <= 0.",
            UserWarning,
            stacklevel=3,
        )

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        super()._update_info_buffer(infos, dones)
        if dones is None:
            return
        for i, info in enumerate(infos):
            err = info.get(self.tracking_error_key)
            if err is not None:
                self._ep_sq_error[i] += float(np.sum(np.square(err)))
                self._ep_steps[i] += 1
            if dones[i]:
                if self._ep_steps[i] > 0:
                    self._tracking_rmse_buffer.append(float(np.sqrt(self._ep_sq_error[i] / self._ep_steps[i])))
                self._ep_sq_error[i], self._ep_steps[i] = 0.0, 0

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, Any]:
        if self.env is not None and len(self._ep_steps) != self.env.num_envs:
            self._ep_sq_error, self._ep_steps = np.zeros(self.env.num_envs), np.zeros(self.env.num_envs, dtype=int)
        if reset_num_timesteps or self._last_obs is None:
            # The env is reset, so the MPC's warm starts are stale.
            self.policy.reset()
        return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)

    def dump_logs(self) -> None:
        """Write the MPC statistics of the rollout since the last dump and the tracking RMSE, then SB3's logs."""
        stats = self.policy.mpc_stats
        if stats["solves"] > 0:
            self.logger.record("mpc/solve_ms", stats["solve_ms"])
            self.logger.record("mpc/sqp_iterations", stats["sqp_iterations"])
        self.logger.record("mpc/failures", int(self.policy.solver.n_failures))
        self.logger.record("mpc/obs_out_of_bounds", self.policy.n_out_of_bounds)
        self.policy.reset_mpc_stats()
        if len(self._tracking_rmse_buffer) > 0:
            self.logger.record("rollout/tracking_rmse", safe_mean(list(self._tracking_rmse_buffer)))
        super().dump_logs()

    # ------------------------------------------------------------------ critic training
    @property
    def n_updates(self) -> int:
        """Critic gradient steps taken so far (logged as ``train/n_updates``)."""
        return int(self._n_updates)

    def n_step_target(self, data: ReplayBufferSamples) -> th.Tensor:
        """The bootstrapped n-step return ``R_n (B,)`` of a batch (paper eq. 4), with the target critic.

        ``data.rewards`` already holds the discounted reward sum and ``data.discounts`` the ``gamma^k`` of the
        bootstrap (``k <= n`` when the segment stops early); ``data.dones`` masks terminations, not truncations.
        """
        discounts = data.discounts if data.discounts is not None else th.full_like(data.rewards, self.gamma)
        with th.no_grad():
            next_v = self.policy.value_target(self.policy.value_input(data.next_observations))  # (B,)
        return data.rewards.reshape(-1) + discounts.reshape(-1) * (1.0 - data.dones.reshape(-1)) * next_v

    def off_data_inputs(self, s: th.Tensor) -> th.Tensor:
        """Uniform value inputs ``(B, n_value)`` in the bounding box of the batch's inputs ``s (B, n_value)``, widened by
        ``value_prior_margin`` times its width on every side (the points of the off-data prior)."""
        lo, hi = s.min(dim=0).values, s.max(dim=0).values
        pad = self.value_prior_margin * (hi - lo)
        return lo - pad + (hi - lo + 2 * pad) * th.rand_like(s)

    def critic_loss(self, data: ReplayBufferSamples) -> dict[str, th.Tensor]:
        """The critic's loss on a batch and its parts.

        :return: ``loss`` (to minimise), ``mse`` (``mean((R_n - V)^2)``), ``grad_penalty`` (``mean(||dV/ds||^2)``,
            unweighted), ``l2`` (``||theta||^2``), ``prior`` (``mean((V(s_off) - min R_n)^2)``, unweighted; 0 when
            ``value_prior_weight`` is 0), ``plan_gap`` (``mean V(s_plan) - mean V(s)``; 0 when ``plan_conservatism``
            is 0 or no plan is stored yet) and ``value_mean``
        """
        target = self.n_step_target(data)
        s = self.policy.value_input(data.observations)
        if self.beta > 0:
            s = s.detach().requires_grad_(True)
        v = self.policy.value_net(s)  # (B,)
        mse = th.mean((target - v) ** 2)
        if self.beta > 0:
            # create_graph: the penalty is differentiated again w.r.t. theta (double backprop).
            (grad_s,) = th.autograd.grad(v.sum(), s, create_graph=True)  # (B, n_value)
            grad_penalty = th.mean(th.sum(grad_s**2, dim=-1))
        else:
            grad_penalty = th.zeros((), device=v.device)
        l2 = self.policy.value_net.weight_norm()
        loss = mse + self.beta * grad_penalty + self.weight_decay * l2
        prior = th.zeros((), device=v.device)
        if self.value_prior_weight > 0:
            with th.no_grad():
                s_off = self.off_data_inputs(s.detach())
                floor = target.min()
            prior = th.mean((self.policy.value_net(s_off) - floor) ** 2)
            loss = loss + self.value_prior_weight * prior
        plan_gap = th.zeros((), device=v.device)
        if self.plan_conservatism > 0 and len(self.plan_states) > 0:
            s_plan = th.as_tensor(self.plan_states.sample(len(v), self._plan_rng), device=v.device)  # (B, n_value)
            plan_gap = self.policy.value_net(s_plan).mean() - v.mean()
            loss = loss + self.plan_conservatism * target.std(correction=0).detach() * plan_gap
        return {
            "loss": loss,
            "mse": mse,
            "grad_penalty": grad_penalty,
            "l2": l2,
            "prior": prior,
            "plan_gap": plan_gap,
            "value_mean": v.detach().mean(),
        }

    def train(self, gradient_steps: int, batch_size: int = 128) -> None:
        """Take ``gradient_steps`` critic updates, Polyak-update the target, and pass the new weights to the MPC."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        logs: dict[str, list[float]] = {"critic_loss": [], "grad_penalty": [], "value_mean": [], "loss": []}
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            self._check_batch(data)
            parts = self.critic_loss(data)
            if not th.isfinite(parts["loss"]):
                raise FloatingPointError(
                    f"The critic loss became non-finite at update {self._n_updates} on a finite batch (mse="
                    f"{parts['mse'].item()}, grad_penalty={parts['grad_penalty'].item()}); the MPC keeps its last finite "
                    "weights. " + _DIVERGENCE_HINT
                )
            self.policy.optimizer.zero_grad()
            parts["loss"].backward()
            self.policy.optimizer.step()
            polyak_update(self.policy.value_net.parameters(), self.policy.value_target.parameters(), self.tau)
            logs["critic_loss"].append(parts["mse"].item())
            logs["grad_penalty"].append(parts["grad_penalty"].item())
            logs["value_mean"].append(parts["value_mean"].item())
            logs["loss"].append(parts["loss"].item())
            if self.value_prior_weight > 0:
                logs.setdefault("value_prior", []).append(parts["prior"].item())
            if self.plan_conservatism > 0:
                logs.setdefault("plan_gap", []).append(parts["plan_gap"].item())
        self.policy.set_training_mode(False)
        self._maybe_identify()
        if self.gate_every > 0:
            self._maybe_gate()
        else:
            try:
                self.policy.sync_mpc()
            except FloatingPointError as e:
                raise FloatingPointError(f"{e} (after update {self._n_updates}). {_DIVERGENCE_HINT}") from e
        self.logger.record("train/n_updates", self._n_updates)
        for key, values in logs.items():
            if values:
                self.logger.record(f"train/{key}", float(np.mean(values)))

    def _maybe_identify(self) -> None:
        """Fit the model's parameters to a replay batch every ``identify_every`` env steps and plan with the result;
        a fit that does not end ``"updated"`` changes nothing, and is counted (``model/identification_<status>``)."""
        if self.identifier is None or self.num_timesteps - self._last_identified < self.identify_every:
            return
        self._last_identified = self.num_timesteps
        obs, actions, next_obs = self.identification_batch(self.identify_batch_size)
        result = self.identifier.fit(obs, actions, next_obs, self.policy.model_parameters.cpu().numpy())
        self.identification_counts[result.status] += 1
        if result.status == "updated":
            self.policy.set_model_parameters(result.params)
        for spec, value in zip(self.identifier.specs, self.policy.model_parameters.cpu().numpy(), strict=True):
            self.logger.record(f"model/{spec.name}", float(value))
        for status, count in self.identification_counts.items():
            self.logger.record(f"model/identification_{status}", count)

    def identification_batch(self, batch_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Up to ``batch_size`` one-step transitions ``(obs (B, obs_dim), action (B, n_act), next_obs (B, obs_dim))``
        drawn from the replay's stored rows (the n-step samples are the critic's), actions as the env took them."""
        buffer = self.replay_buffer
        rows = buffer.buffer_size if buffer.full else buffer.pos
        flat = self._plan_rng.choice(rows * buffer.n_envs, size=min(batch_size, rows * buffer.n_envs), replace=False)
        idx, env = np.divmod(flat, buffer.n_envs)
        actions = self.policy.unscale_action(buffer.actions[idx, env].astype(np.float64))
        return buffer.observations[idx, env].astype(np.float64), actions, buffer.next_observations[idx, env].astype(np.float64)

    def _training_env_spec(self) -> gym.envs.registration.EnvSpec | None:
        """The training env's spec, from which the gate makes its own env (``None`` if it has none)."""
        return self.env.get_attr("spec")[0] if self.env is not None else None

    def _gate_env(self) -> gym.Env:
        """``gate_env``, or a copy of the training env: its arguments, time limit and wrappers, but not the wrappers
        gymnasium cannot re-create (no recorded arguments, such as SB3's Monitor, which the gate does not need)."""
        if self.gate_env is not None:
            return self.gate_env
        spec = self._training_env_spec()
        if spec is None:
            raise ValueError(
                f"DVMPC gate_every={self.gate_every} needs a gate_env, or a training env made by gymnasium.make (its spec "
                "is how the gate makes its own copy); this env has no spec."
            )
        wrappers = tuple(w for w in spec.additional_wrappers if w.kwargs is not None)
        return gym.make(dataclasses.replace(spec, additional_wrappers=wrappers))

    def gate_interval(self, last: int) -> int:
        """Env steps from a gate at ``last`` steps to the next: ``gate_first`` from the start, then the steps so far
        (the interval doubles), at most ``gate_every``. So the default gates at 1,000, 2,000, 4,000, 8,000, 12,000..."""
        return min(self.gate_every, max(self.gate_first, last))

    def _maybe_gate(self) -> None:
        """Run the gate when :meth:`gate_interval` env steps have passed since the last one (see :mod:`sb3_dvmpc.gate`)."""
        if self.gate is None:
            # Starts the training never draws from the same generator: the seed's own block, far from evaluation seeds.
            seed = 1_000_003 * (1 + (self.seed or 0)) % 2**31
            self.gate = ActorGate(self._gate_env(), self.gate_episodes, seed, self.gate_tolerance, self.gate_confirm_episodes)
        elif self.gate.env is None:  # a loaded model: the env is not saved
            self.gate.env = self._gate_env()
        last = self.gate.history[-1].steps if self.gate.history else 0
        if self.num_timesteps - last < self.gate_interval(last):
            return
        steps: list[StepData] = []
        self.gate.record = steps.append if self.gate_to_replay and self.n_envs == 1 else None
        with th.random.fork_rng(devices=[]):  # the evaluator's construction must not move the training's generators
            np_state = np.random.get_state()
            decision = self.gate.decide(self.policy, self.num_timesteps)
            np.random.set_state(np_state)
        self._store_gate_steps(steps)
        self.logger.record("gate/accepted", int(decision.accepted))
        self.logger.record("gate/candidate_return", decision.candidate)
        self.logger.record("gate/incumbent_return", decision.incumbent)
        self.logger.record("gate/acceptances", sum(d.accepted for d in self.gate.history))
        self.logger.record("gate/env_steps", self.gate.env_steps)

    def _store_gate_steps(self, steps: list[StepData]) -> None:
        """Append the gate's episodes (one env's) to the replay buffer. A training episode they interrupt gets its
        last stored step marked as a time-limit end, so that no n-step window runs from it into the gate's steps: its
        target is bootstrapped from its own next observation, as at a time limit (SB3's n-step buffer marks its own
        last row so). A step that ended its episode already stops every window and keeps its flags."""
        if not steps:
            return
        buffer = self.replay_buffer
        if buffer.pos > 0 or buffer.full:
            last = buffer.pos - 1
            buffer.timeouts[last] = np.logical_or(buffer.timeouts[last], np.logical_not(buffer.dones[last]))
        for i, step in enumerate(steps):
            done = step.terminated or step.truncated
            next_obs = step.info["terminal_observation"] if done else steps[i + 1].obs
            info = {"TimeLimit.truncated": step.truncated and not step.terminated}
            action = self.policy.scale_action(np.asarray(step.action, dtype=np.float32))
            buffer.add(step.obs[None], np.asarray(next_obs)[None], action[None], np.array([step.reward]), np.array([done]),
                       [info])  # fmt: skip

    # ------------------------------------------------------------------ SB3 plumbing
    def learn(
        self: SelfDVMPC,
        total_timesteps: int = DEFAULT_TIMESTEPS,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DVMPC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDVMPC:
        """Collect ``total_timesteps`` env steps with the MPC and train the critic as it goes (SB3's ``learn``).

        :param total_timesteps: env steps to collect; by default :data:`DEFAULT_TIMESTEPS` (the paper's 3,000 samples)
        :param callback: SB3 callback(s) called at every step
        :param log_interval: log every this many episodes
        :param tb_log_name: name of the TensorBoard run
        :param reset_num_timesteps: start the step count (and the logs) anew
        :param progress_bar: show SB3's progress bar (tqdm and rich)
        """
        threads = th.get_num_threads()
        if self.torch_threads is not None:
            th.set_num_threads(self.torch_threads)
        try:
            return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
        finally:
            th.set_num_threads(threads)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfDVMPC],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        prediction_model: str = "check",
        **kwargs: Any,
    ) -> SelfDVMPC:
        """SB3's ``load``, which also checks that ``env`` is the task the model was trained on.

        SB3 checks the env's spaces; the dense and the sparse variant of a task have the same spaces, but not the same
        prediction model (the MPC's reward). So the env's ``prediction_model()`` is compared with the saved one too.

        :param prediction_model: what to do when they differ: ``"check"`` (the default) raises ``ValueError`` naming
            both; ``"saved"`` keeps the saved model (it plans as it was trained, e.g. a deliberate model mismatch);
            ``"env"`` plans with the env's from now on, keeping the critic's weights (a mode that needs the reward in
            the cost becomes ``"dmpc"`` if the env's reward is not differentiable, with a warning)
        :param kwargs: see SB3's ``BaseAlgorithm.load``
        """
        if prediction_model not in LOAD_PREDICTION_MODELS:
            raise ValueError(f"DVMPC.load prediction_model={prediction_model!r}; allowed: {LOAD_PREDICTION_MODELS}.")
        return super().load(
            path, env=env, device=device, custom_objects=custom_objects, print_system_info=print_system_info,
            force_reset=force_reset, _load_prediction_model=prediction_model, **kwargs,
        )  # fmt: skip

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        # The mode may have been switched after construction; the saved model reloads in the current one.
        self.policy_kwargs.update(self.policy.mpc_kwargs)
        self.policy_kwargs["mode"] = self.policy.mode
        if self.policy.value_goal_derived:  # saved as given, so that the loaded policy neither derives nor warns again
            self.policy_kwargs["value_input_offset"] = self.policy.value_input_offset
        super().save(path, exclude=exclude, include=include)

    def _excluded_save_params(self) -> list[str]:
        # The aliases are saved in the policy's state dict; episode accumulators belong to the running envs, which are
        # not saved either, nor is the gate's env (the gate itself pickles without its env and evaluator), nor the
        # planner's recent states (like the replay buffer, they refill as the loaded model acts).
        return [
            *super()._excluded_save_params(), "critic", "critic_target", "_ep_sq_error", "_ep_steps", "gate_env",
            "_warned_positive_reward", "plan_states", "identifier",
        ]  # fmt: skip

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # The policy's state dict holds the critic and its target; the MPC is rebuilt from policy_kwargs.
        return ["policy", "policy.optimizer"], []
