"""The robots' prediction models without their goal hint: what a new user's model looks like before it names a goal.

``value_input_goal`` is optional in the prediction-model interface; without it the policy derives the value's goal
from the reward (:mod:`sb3_dvmpc.mpc.goal`). These subclasses drop the hint from the UGV's and the cart-pole's models,
and change nothing else, so that a benchmark can compare learning with and without it (``benchmarks/learning.py
--no-goal-hint``, the cart-pole experiment's ``"goal_hint": false`` variants).
"""

from __future__ import annotations

from typing import Any

from cartpole_envs.prediction import CartPolePredictionModel
from ugv_envs.prediction import UGVPredictionModel


class _WithoutGoal:
    """Mixin: ``value_input_goal`` is missing (``hasattr`` is False), as in a model that never named it."""

    @property
    def value_input_goal(self) -> tuple[float, ...]:
        raise AttributeError(f"{type(self).__name__} names no value_input_goal")


class UGVWithoutGoal(_WithoutGoal, UGVPredictionModel):
    """:class:`~ugv_envs.prediction.UGVPredictionModel` without ``value_input_goal``."""


class CartPoleWithoutGoal(_WithoutGoal, CartPolePredictionModel):
    """:class:`~cartpole_envs.prediction.CartPolePredictionModel` without ``value_input_goal``."""


def without_goal(model: Any) -> Any:
    """A copy of one of the robots' prediction models without its goal hint."""
    for base, cls in ((UGVPredictionModel, UGVWithoutGoal), (CartPolePredictionModel, CartPoleWithoutGoal)):
        if isinstance(model, base):
            copy = cls.__new__(cls)
            copy.__dict__.update(model.__dict__)
            return copy
    raise TypeError(f"no goal-less variant of {type(model).__name__}; known: UGVPredictionModel, CartPolePredictionModel")
