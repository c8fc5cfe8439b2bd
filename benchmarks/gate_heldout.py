"""Probe of a gate's decision: the weights it took, against those they replaced, on starts it never chose them on.

Re-trains a cart-pole zoo entry (``dvmpc_experiments.cartpole``'s learner, the same seed, so the same run) up to a
gate, then drives the incumbent before that gate and the actor after it from three sets of starts: the gate's own (its
seed, then the env's generator, as the gate drives them), the experiment's 10 evaluation starts (``reset(seed=s)``,
``s`` in 1000..1009) and ``--heldout`` more (``reset(seed=s)`` from 3000). It prints success rates and mean returns,
and writes them with the gate's decisions to ``--out``::

    python benchmarks/gate_heldout.py --seed 2 --steps 4000 --out benchmarks/results/gate_heldout.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from dvmpc_experiments.cartpole import SPARSE_ID, evaluate
from dvmpc_experiments.report import jsonable
from sb3_dvmpc.evaluation import mpc_policy, run_episodes
from sb3_dvmpc.zoo import build_model


class _Snapshot(BaseCallback):
    """The actor's weights one step before ``at`` (before the gate that runs at ``at`` env steps)."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at, self.theta = at, None

    def _on_step(self) -> bool:
        if self.num_timesteps == self.at - 1:
            self.theta = self.model.policy.actor_parameters.cpu().numpy().copy()
        return True


def scores(policy: Any, theta: np.ndarray, gate: Any, heldout: int) -> dict[str, Any]:
    """Success and mean return of ``policy`` acting with ``theta`` from the three sets of starts."""
    agent = policy.clone()
    agent.set_actor_parameters(theta)
    out: dict[str, Any] = {}
    agent.reset()
    records = run_episodes(agent, gate.env, gate.n_episodes, seed=gate.seed)
    out["gate_starts"] = {"returns": [float(r.episode_return) for r in records]}
    for name, seeds in (("evaluation_starts", range(1000, 1010)), ("heldout_starts", range(3000, 3000 + heldout))):
        agent.reset()
        result = evaluate(agent, SPARSE_ID, {}, tuple(seeds))
        out[name] = {"success": result["success"], "returns": [e["return"] for e in result["episodes"]]}
    for entry in out.values():
        entry["mean_return"] = float(np.mean(entry["returns"]))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--steps", type=int, default=4000, help="env steps of training; the gate at this step is probed")
    parser.add_argument("--heldout", type=int, default=40)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    snapshot = _Snapshot(args.steps)
    with tempfile.TemporaryDirectory() as folder:
        model = build_model("dvmpc", SPARSE_ID, folder, seed=args.seed)
        model.learn(args.steps, callback=snapshot)
    policy, gate = mpc_policy(model), model.gate
    result = {"seed": args.seed, "steps": args.steps, "decisions": [vars(d) for d in gate.history],
              "incumbent_before": scores(policy, snapshot.theta, gate, args.heldout),
              "actor_after": scores(policy, policy.actor_parameters.cpu().numpy(), gate, args.heldout)}  # fmt: skip
    for name in ("incumbent_before", "actor_after"):
        row = result[name]
        print(f"{name:<17}" + "  ".join(f"{k}: {v.get('success', float('nan')):.3f} / {v['mean_return']:.1f}"
                                        for k, v in row.items()))  # fmt: skip
    if args.out is not None:
        args.out.write_text(json.dumps(jsonable(result), indent=1))


if __name__ == "__main__":
    main()
