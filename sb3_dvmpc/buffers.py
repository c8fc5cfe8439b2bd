"""Replay buffers for DVMPC: SB3's n-step buffer with symmetry (mirror) augmentation.

The paper (Section 3.1, "Experience replay and data augmentation") augments the critic's data with the system's
symmetries, ``V(s) = V(h(s))``. :class:`SymmetricNStepReplayBuffer` does this at sampling time: every sampled n-step
transition is returned together with its mirror image (observations and next observations mapped by ``mirror_obs``,
actions by ``mirror_action``; n-step returns, dones and discounts unchanged), so a batch of ``B`` indices yields
``2 B`` samples. Nothing extra is stored, so ``save_replay_buffer``/``load_replay_buffer`` work as for SB3's buffers.

The maps are callables, or importable ``"module:function"`` strings (so that an RL Zoo YAML file can name them, e.g.
``replay_buffer_kwargs: "dict(mirror_obs='ugv_envs.symmetry:mirror_obs', mirror_action='ugv_envs.symmetry:mirror_action')"``).
:class:`~sb3_dvmpc.DVMPC` fills them from the prediction model's optional ``mirror_obs``/``mirror_action`` methods.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

ArrayMap = Callable[[np.ndarray], np.ndarray]


def resolve_callable(spec: ArrayMap | str | None, name: str = "map") -> ArrayMap | None:
    """Turn a callable or an importable ``"package.module:function"`` string into a callable (``None`` stays ``None``).

    :param spec: the callable, its import path as ``"module:attribute"`` (dots allowed in the attribute), or ``None``
    :param name: what the map is called, for error messages
    :return: the callable, or ``None``
    """
    if spec is None or callable(spec):
        return spec
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise ValueError(f"{name}={spec!r} is invalid: give a callable, None, or an import path 'package.module:function'.")
    module_name, attr_path = spec.split(":")
    try:
        obj: Any = importlib.import_module(module_name)
        for attr in attr_path.split("."):
            obj = getattr(obj, attr)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"{name}={spec!r} cannot be imported: {e}") from e
    if not callable(obj):
        raise ValueError(f"{name}={spec!r} names {type(obj).__name__}, which is not callable.")
    return obj


class SymmetricNStepReplayBuffer(NStepReplayBuffer):
    """SB3's :class:`~stable_baselines3.common.buffers.NStepReplayBuffer`, each batch augmented with its mirror image.

    ``sample(B)`` returns ``2 B`` transitions when augmentation is active: rows ``[0, B)`` are the n-step samples that
    SB3 computes, rows ``[B, 2 B)`` are the same transitions mirrored. Without ``mirror_obs`` it behaves exactly like
    ``NStepReplayBuffer``.

    :param buffer_size: Max number of transitions in the buffer (over all envs)
    :param observation_space: Observation space (a Box: the maps act on flat observations)
    :param action_space: Action space
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Not supported (as for ``NStepReplayBuffer``)
    :param handle_timeout_termination: Treat time-limit truncations as non-terminal (bootstrap through them)
    :param n_steps: Number of rewards summed in each target (the paper's n)
    :param gamma: Discount factor of the n-step return
    :param mirror_obs: Symmetry map of observations ``(B, obs_dim) -> (B, obs_dim)``: callable or ``"module:function"``.
        ``None`` disables augmentation.
    :param mirror_action: Symmetry map of (normalised) actions ``(B, act_dim) -> (B, act_dim)``; ``None`` keeps the
        actions as they are (the value critic does not read them). ``DVMPC(mirror=False)`` builds the buffer without
        maps, which is how augmentation is switched off.
    """

    def __init__(
        self,
        *args: Any,
        mirror_obs: ArrayMap | str | None = None,
        mirror_action: ArrayMap | str | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        # The specs are kept as given (strings pickle anywhere); the resolved callables are looked up lazily.
        self.mirror_obs = mirror_obs
        self.mirror_action = mirror_action
        self._check_maps()

    def _check_maps(self) -> None:
        obs_map = resolve_callable(self.mirror_obs, "mirror_obs")
        act_map = resolve_callable(self.mirror_action, "mirror_action")
        if act_map is not None and obs_map is None:
            raise ValueError("mirror_action is set but mirror_obs is None: augmentation needs the observation map.")
        if obs_map is None:
            return
        # One probe at construction turns a wrong map into a clear error here, not deep inside train().
        probe = np.zeros((2, *self.obs_shape), dtype=self.observations.dtype)
        out = np.asarray(obs_map(probe))
        if out.shape != probe.shape:
            raise ValueError(f"mirror_obs maps observations of shape {probe.shape} to shape {out.shape}; they must agree.")
        if act_map is not None:
            probe_a = np.zeros((2, self.action_dim), dtype=self.actions.dtype)
            out_a = np.asarray(act_map(probe_a))
            if out_a.shape != probe_a.shape:
                raise ValueError(f"mirror_action maps actions of shape {probe_a.shape} to {out_a.shape}; they must agree.")

    @property
    def augmenting(self) -> bool:
        """Whether :meth:`sample` returns mirrored copies."""
        return self.mirror_obs is not None

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        samples = super()._get_samples(batch_inds, env)
        if not self.augmenting:
            return samples
        if env is not None and getattr(env, "norm_obs", False):
            # The mirror is a map of raw observations; it does not commute with a per-entry running normalisation.
            raise ValueError(
                "SymmetricNStepReplayBuffer cannot mirror normalised observations: use VecNormalize(norm_obs=False)."
            )
        obs_map = resolve_callable(self.mirror_obs, "mirror_obs")
        act_map = resolve_callable(self.mirror_action, "mirror_action")
        assert obs_map is not None

        def mirrored(t: th.Tensor, fn: ArrayMap) -> th.Tensor:
            out = np.asarray(fn(t.cpu().numpy()), dtype=t.cpu().numpy().dtype)
            return th.cat([t, th.as_tensor(out, device=t.device)], dim=0)

        def repeated(t: th.Tensor | None) -> th.Tensor | None:
            return None if t is None else th.cat([t, t], dim=0)

        return ReplayBufferSamples(
            observations=mirrored(samples.observations, obs_map),
            actions=mirrored(samples.actions, act_map) if act_map is not None else repeated(samples.actions),
            next_observations=mirrored(samples.next_observations, obs_map),
            dones=repeated(samples.dones),
            rewards=repeated(samples.rewards),
            discounts=repeated(samples.discounts),
        )


class PlanStateBuffer:
    """A ring of the value inputs at which the MPC read its value: the planner's own states.

    DVMPC's ``plan_conservatism`` penalises ``V`` there against ``V`` on the replay data (as CQL does for a Q's
    maximising actions, and COMBO for model roll-outs), so that an upward error is trained away exactly where the
    optimiser goes. One row per control step is kept (a stage drawn uniformly from those the mode reads), so the
    ring spans the same number of recent steps whatever the horizon; it is not saved with the model, and refills.

    :param capacity: rows kept (the oldest are overwritten)
    :param n_value: entries of a value input
    """

    def __init__(self, capacity: int, n_value: int) -> None:
        if not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"PlanStateBuffer capacity={capacity!r} is invalid: an int >= 1.")
        self.rows = np.zeros((capacity, n_value), dtype=np.float32)  # (capacity, n_value)
        self.pos = 0
        self.full = False

    def __len__(self) -> int:
        return len(self.rows) if self.full else self.pos

    def add(self, s: np.ndarray) -> None:
        """Append value inputs ``s (K, n_value)``; non-finite rows are dropped."""
        s = np.asarray(s, dtype=np.float32).reshape(-1, self.rows.shape[1])
        for row in s[np.all(np.isfinite(s), axis=1)]:
            self.rows[self.pos] = row
            self.pos = (self.pos + 1) % len(self.rows)
            self.full = self.full or self.pos == 0

    def sample(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """``batch_size`` rows ``(batch_size, n_value)`` drawn uniformly with replacement; the buffer must not be empty."""
        if len(self) == 0:
            raise ValueError("PlanStateBuffer.sample: the buffer is empty.")
        return self.rows[rng.integers(0, len(self), size=batch_size)]
