"""Cart-pole swing-up environments for gymnasium: the project's second robot.

Importing the package registers the environments, so that both of these work::

    import gymnasium as gym
    env = gym.make("cartpole_envs:CartPole/SwingUp-v0", force_time_constant=0.1)  # imports cartpole_envs itself

    import cartpole_envs  # noqa: F401
    env = gym.make("CartPole/SwingUpSparse-v0")

| id                           | reward (``cartpole_envs.rewards``)                                     |
|------------------------------|------------------------------------------------------------------------|
| ``CartPole/SwingUp-v0``       | dense: upright, centred, slow; in ``(-1, 0]``                           |
| ``CartPole/SwingUpSparse-v0`` | sparse: ``0`` while ``cos theta > 0.95`` and ``|x| < 0.25`` m, else ``-1`` |

Both ids take every argument of :class:`~cartpole_envs.swingup_env.CartPoleSwingUpEnv`; they differ only in the
default of ``reward``. The env truncates its own episodes (10 s), so no ``max_episode_steps``.
"""

from __future__ import annotations

import gymnasium as gym

from cartpole_envs.swingup_env import CartPoleSwingUpEnv

__all__ = ["CartPoleSwingUpEnv", "ENV_IDS"]

ENV_IDS: dict[str, str] = {"CartPole/SwingUp-v0": "dense", "CartPole/SwingUpSparse-v0": "sparse"}
"""The registered ids and their default reward."""

for _env_id, _reward in ENV_IDS.items():
    if _env_id not in gym.registry:  # re-imports (e.g. importlib.reload) must not warn about overriding
        gym.register(id=_env_id, entry_point="cartpole_envs.swingup_env:CartPoleSwingUpEnv", kwargs={"reward": _reward})
