"""The MPC's view of DeepMind Control's cart-pole: the package's cart-pole prediction model with MuJoCo's parameters
and DMC's rewards.

It is ``cartpole_envs.prediction.CartPolePredictionModel`` (the same state, observation layout, value input, bounds,
Expert weights and mirror maps) on :func:`dmc_envs.model.dmc_cartpole_params`, with the reward replaced. It implements
``sb3_dvmpc.mpc.interface.PredictionModel`` structurally and does not import ``sb3_dvmpc``.

Reward of a control period
--------------------------
The env's training reward of one period is ``sum_i (r_i + reward_offset)`` over its ``action_repeat`` DMC steps
(``r_i`` DMC's reward, :mod:`dmc_envs.rewards`). The model's is ``action_repeat * (r(x_j, u_j) + reward_offset)``,
``r`` exact as a function, with two approximations:

* **one evaluation per period**: the state ``x_j`` the period reaches stands for its ``action_repeat`` sub-steps' (a
  right rectangle rule over 0.05 s);
* **the input it reads**: the MPC gives a stage's reward the stage's own input ``u_j`` (``sb3_dvmpc.mpc.costs``: the
  reward of the period ending at ``x_j`` sits on stage ``j`` with ``u_j``, and the terminal stage reads ``u = 0``),
  while DMC's small-control factor ``(5 - a^2) / 5`` reads the period's own input ``u_{j-1}``. The factor moves the
  reward by at most 20%.

With the default ``reward_offset = -1`` every period's reward is ``<= 0``, as the value's default non-positive output
and the Gauss-Newton form of a reward without residuals (``-r = (sqrt(-r))^2``) need; a model with
``reward_offset = 0`` (DMC's own reward, ``>= 0``) needs ``value_output="linear"`` and no reward in the cost.
"""

from __future__ import annotations

from typing import Any

import casadi as ca

from cartpole_envs.prediction import CartPolePredictionModel
from dmc_envs.model import dmc_cartpole_params
from dmc_envs.rewards import REWARD_FUNCTIONS


class DMCCartPolePredictionModel(CartPolePredictionModel):
    """The package's cart-pole model of MuJoCo's cart-pole, with DMC's reward of a control period.

    :param reward: ``"dense"`` (DMC's smooth ``swingup`` reward; differentiable) or ``"sparse"`` (``swingup_sparse``)
    :param action_repeat: DMC steps of 0.01 s per control period
    :param reward_offset: added to DMC's reward of every DMC step (the env's ``reward_offset``)
    :param value_energy: the pole's energy error in the value input (``CartPolePredictionModel``'s option). Off by
        default here, so that an env that does not ask for it plans with the five-entry value (the sparse DMC zoo
        entry, whose stored runs used it); the dense entry asks for it through ``env_kwargs`` (the README compares
        both).
    """

    def __init__(self, reward: str = "dense", action_repeat: int = 5, reward_offset: float = -1.0,
                 value_energy: bool = False) -> None:  # fmt: skip
        super().__init__(dmc_cartpole_params(action_repeat), reward, value_energy=value_energy)
        self.action_repeat = action_repeat
        self.reward_offset = float(reward_offset)

    def __repr__(self) -> str:
        return (f"DMCCartPolePredictionModel(reward={self.reward_type!r}, action_repeat={self.action_repeat}, "
                f"reward_offset={self.reward_offset}, value_energy={self.value_energy})")  # fmt: skip

    def _key(self) -> tuple[Any, ...]:
        return self.reward_type, self.action_repeat, self.reward_offset, self.value_energy

    def __eq__(self, other: object) -> bool:
        return isinstance(other, DMCCartPolePredictionModel) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def reward_residuals(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> None:
        """``None``: DMC's dense reward is a product of factors, not a sum of squares."""
        del x, u, ref
        return None

    def reward(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX:
        """``action_repeat * (r(x, u) + reward_offset)``, ``r`` DMC's reward of a DMC step reaching ``x`` under the
        force ``u`` (N); see the module docstring for the approximations."""
        del ref
        a = u[0] / self.params.force_max
        return self.action_repeat * (REWARD_FUNCTIONS[self.reward_type](*self._task(x), a) + self.reward_offset)
