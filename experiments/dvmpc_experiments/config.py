"""What the experiments train and evaluate: the training recipes (runs), the controllers, budgets and seeds.

Full runs follow the issue's protocol: DVMPC over 5 seeds, evaluated every 1,000 env steps (10,000 steps on the dense
reward, 20,000 on the sparse one, the budgets of ``benchmarks/learning.py`` target2 and target4); SAC, TD3 and PPO from
the packaged RL Zoo configs over 3 seeds, evaluated every 5,000 steps, with 100k steps for SAC and TD3 and 300k for
PPO; every learned controller trained on random paths at tau = 0.6. ``--quick`` keeps the protocol and shrinks it: one
seed, a few hundred steps, 5 s episodes and the fixed starts only, so that every experiment runs in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from dvmpc_experiments.scheduler import Scheduler
from dvmpc_experiments.store import package_defaults

TAUS: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
"""The turning lags of the model-mismatch experiment, in s (the MPC's model always assumes tau = 0)."""
TRAIN_TAU = 0.6
"""The turning lag every learned controller is trained (and, outside the mismatch experiment, evaluated) at."""
MODEL_FREE: tuple[str, ...] = ("sac", "td3", "ppo")
"""The model-free baselines, trained by SB3 from the packaged ``zoo_configs/<algo>.yml``."""


@dataclass(frozen=True)
class RunSpec:
    """One training recipe, run once per seed; its curve evaluates ``curve`` every ``eval_every`` env steps (and
    before the first) on the evaluation set, with the run's own reward."""

    name: str
    algo: str
    """``"dvmpc"`` (the package's defaults) or a model-free algorithm of :data:`MODEL_FREE` (its zoo config)."""
    reward: str
    steps: int
    eval_every: int
    seeds: int
    curve: tuple[str, ...]
    """Controllers (keys of :data:`CONTROLLERS`) of this run evaluated at every curve point."""
    hyperparams: tuple[tuple[str, Any], ...] = ()
    """Overrides of the recipe's hyperparameters (the sparse run's envelope; the quick runs' smaller warm-ups and
    rollouts)."""
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    """Arguments of this run's training env besides the configuration's (the identified run's ``model_turn_lag``)."""


@dataclass(frozen=True)
class Controller:
    """An evaluated controller: a yardstick MPC (no ``run``) in ``mode``, or a run's model, DVMPC's in an MPC mode."""

    run: str | None = None
    mode: str | None = None
    oracle: bool = False
    """A yardstick with the plant's true turning lag in its model at every evaluation tau (the physical limit that a
    controller's model mismatch keeps it from; :func:`~dvmpc_experiments.evaluation.oracle_policy`)."""


CONTROLLERS: dict[str, Controller] = {
    "Naive": Controller(mode="naive"),
    "Expert": Controller(mode="expert"),
    "Naive oracle": Controller(mode="naive", oracle=True),
    "Expert oracle": Controller(mode="expert", oracle=True),
    "TDMPC": Controller("dvmpc", "tdmpc"),
    "DMPC": Controller("dvmpc", "dmpc"),
    "TDMPC identified": Controller("dvmpc_ident", "tdmpc"),
    "DMPC identified": Controller("dvmpc_ident", "dmpc"),
    "sparse DMPC": Controller("dvmpc_sparse", "dmpc"),
    "SAC": Controller("sac"),
    "TD3": Controller("td3"),
    "PPO": Controller("ppo"),
}
"""Every controller of the experiments. TDMPC and DMPC are the dense run's value in the paper's two actors (trained
with TDMPC roll-outs); sparse DMPC is the value trained on the sparse reward with DMPC roll-outs; the identified ones
are the dense run's with the turning lag in the MPC's model, its time constant identified online (``model_turn_lag``).
The oracles are Naive and Expert with the plant's true lag in their model."""


SPARSE_ENVELOPE = 1.0
"""The sparse UGV runs' ``value_envelope`` (the dense default is 0.7; see :data:`SPARSE_HYPERPARAMS`)."""
SPARSE_HYPERPARAMS: tuple[tuple[str, Any], ...] = (("policy_kwargs", {"value_envelope": SPARSE_ENVELOPE}),)
"""The sparse run's one setting besides the reward, the actor and the budget (as in ``benchmarks/learning.py``
target4 and the sparse entry of ``zoo_configs/dvmpc.yml``): a stronger envelope, the prior being all a sparse value
has away from the box."""


def full_runs(dvmpc_seeds: int = 5, model_free_seeds: int = 3) -> dict[str, RunSpec]:
    """The runs of a full reproduction (the budgets and evaluation intervals of the issue)."""
    model_free = {"sac": 100_000, "td3": 100_000, "ppo": 300_000}
    runs = {
        "dvmpc": RunSpec("dvmpc", "dvmpc", "dense", 10_000, 1_000, dvmpc_seeds, ("TDMPC", "DMPC")),
        "dvmpc_sparse": RunSpec("dvmpc_sparse", "dvmpc", "sparse", 20_000, 1_000, dvmpc_seeds, ("sparse DMPC",),
                                SPARSE_HYPERPARAMS),
        "dvmpc_ident": RunSpec("dvmpc_ident", "dvmpc", "dense", 10_000, 1_000, dvmpc_seeds,
                               ("TDMPC identified", "DMPC identified"), env_kwargs=(("model_turn_lag", True),)),
    }
    for algo, steps in model_free.items():
        runs[algo] = RunSpec(algo, algo, "dense", steps, 5_000, model_free_seeds, (algo.upper(),))
    return runs


QUICK_HYPERPARAMS: dict[str, tuple[tuple[str, Any], ...]] = {
    "sac": (("learning_starts", 100),),
    "td3": (("learning_starts", 100),),
    "ppo": (("n_steps", 64),),
}
"""Quick runs only: warm-ups and rollouts that fit a few hundred steps (the configs' 1,000-step warm-up and 4 x 1,024
rollout would not train at all)."""


@dataclass(frozen=True)
class Config:
    """Everything an experiment needs to know besides its output folder."""

    runs: dict[str, RunSpec]
    quick: bool = False
    n_spread: int = 2
    """Seeded spread starts per evaluation path (besides the fixed starts)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Arguments of every training and evaluation env (quick: 5 s episodes)."""
    workers: int = 2
    """Processes at once (see :class:`~dvmpc_experiments.scheduler.Scheduler`); not part of any run's key."""
    backend: str = "local"
    """Where the runs go, ``"local"`` or ``"ray"``; not part of any run's key (the backend changes no result)."""
    address: str | None = None
    """With ``backend="ray"``: the cluster to join; ``None``: a local Ray."""
    seeds: int | None = None
    """``--seeds``, for experiments that keep their own runs (cart-pole); ``None``: each learner's default."""
    taus: tuple[float, ...] = TAUS
    train_tau: float = TRAIN_TAU

    def key(self, run: str) -> dict[str, Any]:
        """What a run's result depends on, the package's defaults included: a run's key in the run store
        (:mod:`~dvmpc_experiments.store`), where a changed key is a new run."""
        spec = self.runs[run]
        return {
            "algo": spec.algo,
            "reward": spec.reward,
            "steps": spec.steps,
            "eval_every": spec.eval_every,
            "curve": list(spec.curve),
            "hyperparams": dict(spec.hyperparams),
            "n_spread": self.n_spread,
            "env_kwargs": {**self.env_kwargs, **dict(spec.env_kwargs)},
            "tau": self.train_tau,
            "defaults": package_defaults(),
        }

    def scheduler(self) -> Scheduler:
        """The scheduler of this configuration's backend and workers."""
        return Scheduler(self.backend, self.workers, self.address)


def make_config(quick: bool = False, seeds: int | None = None, workers: int | None = None, backend: str = "local",
                address: str | None = None) -> Config:  # fmt: skip
    """The full protocol, or the quick one; ``seeds`` sets every run's number of seeds; ``workers``, ``backend`` and
    ``address`` are the scheduler's (checked here, before any run)."""
    sched = Scheduler(backend, workers, address)
    where = {"workers": sched.workers, "backend": backend, "address": address}
    if not quick:
        runs = full_runs() if seeds is None else full_runs(seeds, seeds)
        return Config(runs, seeds=seeds, **where)
    runs = {
        name: replace(spec, steps=300, eval_every=150, seeds=seeds or 1,
                      hyperparams=spec.hyperparams + QUICK_HYPERPARAMS.get(name, ()))
        for name, spec in full_runs().items()
    }
    return Config(runs, quick=True, n_spread=0, env_kwargs={"episode_duration": 5.0}, seeds=seeds, **where)
