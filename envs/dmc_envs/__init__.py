"""DeepMind Control's cart-pole (dm_control, MuJoCo) for gymnasium: the project's third robot, and a shared benchmark.

Importing the package registers the environments (it does not import dm_control; making an env does)::

    import gymnasium as gym
    env = gym.make("dmc_envs:DMC/CartPoleSwingUpSparse-v0")  # imports dmc_envs itself

| id                             | DMC task                                          | reward type |
|--------------------------------|---------------------------------------------------|-------------|
| ``DMC/CartPoleSwingUp-v0``       | ``suite.load("cartpole", "swingup")``               | dense       |
| ``DMC/CartPoleSwingUpSparse-v0`` | ``suite.load("cartpole", "swingup_sparse")``        | sparse      |

Both ids take every argument of :class:`~dmc_envs.cartpole_env.DMCCartPoleEnv`; they differ only in ``task``. The env
truncates its own episodes (1000 DMC steps), so no ``max_episode_steps``. Needs the ``[dmc]`` extra
(``dm-control==1.0.50``, ``mujoco==3.17.0``).
"""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENV_IDS"]

ENV_IDS: dict[str, str] = {"DMC/CartPoleSwingUp-v0": "swingup", "DMC/CartPoleSwingUpSparse-v0": "swingup_sparse"}
"""The registered ids and their DMC task."""

for _env_id, _task in ENV_IDS.items():
    if _env_id not in gym.registry:  # re-imports (e.g. importlib.reload) must not warn about overriding
        gym.register(id=_env_id, entry_point="dmc_envs.cartpole_env:DMCCartPoleEnv", kwargs={"task": _task})
