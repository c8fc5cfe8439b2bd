"""Gated actor updates: the MPC takes the critic's new weights only where a paired evaluation shows them no worse.

An MPC with a learned value can lose what its start could do: the value is fitted to the data the actor produced,
and an actor that plans on a value fitted to its own failures fails more (the README's cart-pole section shows
it). Safe policy improvement (HCPI, Thomas et al., ICML 2015; SPIBB, Laroche et
al., ICML 2019) accepts a new policy only where the data show it is no worse than the one it replaces. Here the
check is a paired closed-loop evaluation: the candidate (the critic's current weights) and the incumbent (the weights
the MPC acts with) drive the same episodes from the same seeded starts of a copy of the training env, and the
candidate is taken when its mean return is no worse than the incumbent's, and than the best accepted so far, by more
than a tolerance. The starts are the same at every gate, so the incumbent's returns are known from when it was
accepted and each gate costs the candidate's episodes alone; they are real env steps, counted apart from the
training steps (:attr:`ActorGate.env_steps`). The critic itself always learns: only the actor waits.

Fixed starts are a fixed sample: over many gates, the candidates that pass are partly those that happen to suit these
starts (the winner's curse), and a candidate that fails from one start in ten passes ten starts that miss it about one
time in three. So a candidate that passes may be confirmed (``confirm_episodes``) on starts it has never been chosen
on, a new block for every confirmation, against the incumbent driven from the same ones: it is taken only if it is
no worse there too. The confirmation costs episodes only when a candidate passes, which is rare after the first gates.

A gated critic learns from the incumbent's data alone, and a value fitted off its actor's data is what its own plans
exploit (the offline-RL problem): refused candidates then stay bad however long the critic learns. So the gate's
episodes are also handed to a ``record`` callback, by which DVMPC stores them in the replay:
the candidate's own failures are then data the critic learns from, while the MPC that acts keeps what works.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_dvmpc.evaluation import StepData, run_episodes
from sb3_dvmpc.policies import MpcPolicy


@dataclass
class GateDecision:
    """One gate: the mean returns on the gate's starts and what was decided."""

    steps: int
    """The training env steps when the gate ran."""
    candidate: float
    incumbent: float
    best: float
    """The best mean return accepted so far (the start's included)."""
    accepted: bool
    candidate_returns: list[float] = field(default_factory=list)
    """The candidate's return from each of the gate's starts, in their order (what the mean hides: a candidate that
    fails on one start and is faster on the others can have the better mean)."""
    confirm_candidate: list[float] = field(default_factory=list)
    """The candidate's returns from the confirmation's fresh starts (empty: no confirmation ran)."""
    confirm_incumbent: list[float] = field(default_factory=list)
    """The incumbent's returns from the same starts."""


@dataclass
class ActorGate:
    """Paired evaluation of candidate actor weights against the incumbent's, on fixed seeded starts.

    :param env: the env the episodes are driven on (a copy of the training env; it is reset here)
    :param n_episodes: episodes per evaluation
    :param seed: seed of the first start's reset (the later starts continue the env's generator, as SB3's evaluation
        does)
    :param tolerance: how far the candidate's mean return may fall below the best accepted one, as a fraction of
        ``|best|`` (0: no worse at all; ties pass); the same fraction of the incumbent's at a confirmation
    :param confirm_episodes: episodes of the confirmation of a candidate that passes (0: none), from a new block of
        starts each time (``seed + 1_000 * k`` for the k-th confirmation)
    """

    env: gym.Env
    n_episodes: int
    seed: int
    tolerance: float = 0.0
    confirm_episodes: int = 0
    evaluator: MpcPolicy | None = None
    """A copy of the training policy whose MPC drives the gate's episodes (built at the first gate)."""
    incumbent: float | None = None
    """Mean return of the incumbent weights on the gate's starts (None until first measured)."""
    model_parameters: np.ndarray | None = None
    """The model parameters the incumbent's and the best returns were measured with: a policy that plans with others
    (identified since) is a new controller, whose incumbent is measured again and becomes the best."""
    best: float | None = None
    env_steps: int = 0
    """Env steps the gate's episodes have taken."""
    history: list[GateDecision] = field(default_factory=list)
    record: Callable[[StepData], None] | None = None
    """Called with every step of the gate's episodes (DVMPC stores them in its replay buffer); not pickled."""

    def returns(
        self, policy: MpcPolicy, theta: np.ndarray, seed: int | None = None, n_episodes: int | None = None
    ) -> list[float]:
        """Returns of an MPC acting with ``theta`` from each of the gate's starts, or of ``n_episodes`` from ``seed``
        (the evaluator's MPC, warm starts dropped)."""
        if self.evaluator is None:
            self.evaluator = policy.clone()
        self.evaluator.set_actor_parameters(theta)
        self.evaluator.set_model_parameters(policy.model_parameters.cpu().numpy())
        self.evaluator.reset()
        seed, n_episodes = (self.seed, self.n_episodes) if seed is None else (seed, n_episodes or self.n_episodes)
        records = run_episodes(self.evaluator, self.env, n_episodes, seed=seed, callback=self.record)
        self.env_steps += sum(r.length for r in records)
        return [float(r.episode_return) for r in records]

    def mean_return(self, policy: MpcPolicy, theta: np.ndarray) -> float:
        """Mean return of an MPC acting with ``theta`` on the gate's starts."""
        return float(np.mean(self.returns(policy, theta)))

    def decide(self, policy: MpcPolicy, steps: int) -> GateDecision:
        """Evaluate the critic's current weights against the policy's actor weights; on acceptance, make them the
        policy's actor weights. Returns what was decided (also appended to :attr:`history`)."""
        params = policy.model_parameters.cpu().numpy()
        changed = self.model_parameters is not None and not np.array_equal(params, self.model_parameters)
        if self.incumbent is None or changed:
            self.incumbent = self.mean_return(policy, policy.actor_parameters.cpu().numpy())
            self.best = self.incumbent
        self.model_parameters = params.copy()
        assert self.best is not None
        theta = policy.value_net.mpc_parameters()
        returns = self.returns(policy, theta) if np.all(np.isfinite(theta)) else []
        candidate = float(np.mean(returns)) if returns else -np.inf
        slack = self.tolerance * abs(self.best)
        accepted = bool(candidate >= self.best - slack)  # the incumbent is never above the best
        decision = GateDecision(steps, candidate, self.incumbent, self.best, accepted, returns)
        if accepted and self.confirm_episodes > 0:
            decision.accepted = accepted = self._confirm(policy, theta, decision)
        if accepted:
            policy.set_actor_parameters(theta)
            self.incumbent, self.best = candidate, max(self.best, candidate)
        self.history.append(decision)
        return decision

    def _confirm(self, policy: MpcPolicy, theta: np.ndarray, decision: GateDecision) -> bool:
        """Drive the candidate and the incumbent from the next block of fresh starts; True if the candidate's mean
        return there is no worse than the incumbent's (by more than the tolerance)."""
        seed = self.seed + 1_000 * (1 + sum(bool(d.confirm_candidate) for d in self.history))
        incumbent = policy.actor_parameters.cpu().numpy()
        decision.confirm_candidate = self.returns(policy, theta, seed, self.confirm_episodes)
        decision.confirm_incumbent = self.returns(policy, incumbent, seed, self.confirm_episodes)
        reference = float(np.mean(decision.confirm_incumbent))
        return bool(np.mean(decision.confirm_candidate) >= reference - self.tolerance * abs(reference))

    def __getstate__(self) -> dict[str, Any]:
        # The env and the evaluator's MPC are rebuilt, not pickled; the measured returns and the history are kept.
        return {**self.__dict__, "env": None, "evaluator": None, "record": None}
