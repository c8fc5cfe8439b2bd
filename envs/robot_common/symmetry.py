"""The sign helper of the robots' mirror maps (a reflection that negates some entries of an array)."""

from __future__ import annotations

from typing import Any

import numpy as np


def apply_sign(x: Any, sign: np.ndarray) -> Any:
    """``x * sign`` for numpy arrays or torch tensors ``(..., n)``, ``sign (n,)`` of +-1: a new array of ``x``'s float
    dtype (integer arrays become float), a tensor on ``x``'s device."""
    if type(x).__module__.startswith("torch"):
        import torch

        return x * torch.as_tensor(sign, dtype=x.dtype, device=x.device)
    x = np.asarray(x)
    return x * sign.astype(x.dtype if np.issubdtype(x.dtype, np.floating) else float)
