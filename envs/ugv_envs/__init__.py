"""UGV path-tracking environments for gymnasium (Karnchanachari et al., L4DC 2020).

Importing the package registers the environments, so that both of these work::

    import gymnasium as gym
    env = gym.make("ugv_envs:UGV/PathTracking-v0", path="curves")  # imports ugv_envs itself

    import ugv_envs  # noqa: F401
    env = gym.make("UGV/PathTrackingSparse-v0")

| id                          | reward (paper Appendix B)                     |
|-----------------------------|-----------------------------------------------|
| ``UGV/PathTracking-v0``       | dense ``-(x_e^2 + y_e^2)``                      |
| ``UGV/PathTrackingSparse-v0`` | sparse ``-0.5`` outside the 0.1 m box, else 0   |

Both ids take every argument of :class:`~ugv_envs.tracking_env.UGVPathTrackingEnv`; they differ only in the
default of ``reward``. The env truncates its own episodes at the end of the reference, so no ``max_episode_steps``.
"""

from __future__ import annotations

import gymnasium as gym

from ugv_envs.tracking_env import UGVPathTrackingEnv

__all__ = ["UGVPathTrackingEnv", "ENV_IDS"]

ENV_IDS: dict[str, str] = {"UGV/PathTracking-v0": "dense", "UGV/PathTrackingSparse-v0": "sparse"}
"""The registered ids and their default reward."""

for _env_id, _reward in ENV_IDS.items():
    if _env_id not in gym.registry:  # re-imports (e.g. importlib.reload) must not warn about overriding
        gym.register(id=_env_id, entry_point="ugv_envs.tracking_env:UGVPathTrackingEnv", kwargs={"reward": _reward})
