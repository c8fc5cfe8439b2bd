"""Deep Value MPC for Stable-Baselines3: an MPC actor with a learned value critic (Karnchanachari et al., L4DC 2020).

``from sb3_dvmpc import DVMPC, MpcPolicy, SymmetricNStepReplayBuffer``. The names are imported on first use, so that
``import sb3_dvmpc.mpc`` (the system-agnostic MPC) does not pull in Stable-Baselines3.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:
    from sb3_dvmpc.buffers import SymmetricNStepReplayBuffer
    from sb3_dvmpc.dvmpc import DVMPC
    from sb3_dvmpc.policies import MpcPolicy

_EXPORTS: dict[str, str] = {
    "DVMPC": "sb3_dvmpc.dvmpc",
    "MpcPolicy": "sb3_dvmpc.policies",
    "SymmetricNStepReplayBuffer": "sb3_dvmpc.buffers",
}

__all__ = ["DVMPC", "MpcPolicy", "SymmetricNStepReplayBuffer", "__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'sb3_dvmpc' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
