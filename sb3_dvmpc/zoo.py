"""Train, replay, record and tune DVMPC and its model-free baselines with RL Zoo (``rl_zoo3``) itself.

This module is a thin bridge, not a second trainer. It

* registers :class:`~sb3_dvmpc.DVMPC` as ``"dvmpc"`` in ``rl_zoo3``'s ``ALGOS`` and its Optuna sampler/converter in
  ``HYPERPARAMS_SAMPLER``/``HYPERPARAMS_CONVERTER`` (the pattern RL Zoo documents for SBX), so that ``-optimize`` works;
* imports the env packages that register the ids, before RL Zoo looks them up. They are named on the command line
  (RL Zoo's ``--gym-packages``, or an id written ``module:Id``, which imports ``module`` and is passed on as ``Id``:
  RL Zoo checks ids against gymnasium's registry and names its folders after them) or in the conf file's top-level
  ``gym_packages:`` list (the given ``--conf-file``, else the packaged one of the algorithm), which RL Zoo ignores;
* defaults ``--conf-file`` to the packaged ``zoo_configs/<algo>.yml`` when that file has an entry for the env (or a
  ``default:`` one); otherwise RL Zoo's own hyperparameter files apply, and when they have none either, ``train``
  says so and points at the template ``zoo_configs/template.yml`` (a DVMPC entry to copy for a new robot);
* lists every env package it imported for ``train`` under RL Zoo's ``--gym-packages``, which RL Zoo saves in the run's
  ``args.yml``: ``enjoy`` and ``record-video`` import the packages of the run they replay from there;
* makes ``-optimize`` (and ``--trial-id``) use a local Optuna journal file (``<log folder>/<algo>/<env>_optuna.log``)
  and the study name ``<algo>_<env>`` unless ``--storage``/``--study-name`` say otherwise. An RDB URL (SQLite, PostgreSQL)
  lets several processes or machines work on one study;
* then hands over to RL Zoo's ``train``, ``enjoy``, ``record_video`` (run as a module: it has no function entry) and
  plot scripts, with every other argument passed through unchanged.

Usage::

    dvmpc-zoo train --algo dvmpc --env UGV/PathTracking-v0 -tb runs -P
    dvmpc-zoo enjoy --algo dvmpc --env UGV/PathTracking-v0 -f logs/
    dvmpc-zoo record-video --algo dvmpc --env UGV/PathTracking-v0 -f logs/ -n 250
    dvmpc-zoo train --algo dvmpc --env UGV/PathTracking-v0 -optimize --n-trials 20 --storage sqlite:///dvmpc.db --study-name s
    python -m sb3_dvmpc.zoo plot --algo dvmpc --env UGV/PathTracking-v0 -f logs/ -o curve.png
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import runpy
import sys
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

__all__ = ["COMMANDS", "build_model", "config_path", "main", "register"]

COMMANDS: dict[str, str] = {
    "train": "rl_zoo3.train",
    "enjoy": "rl_zoo3.enjoy",
    "record-video": "rl_zoo3.record_video",
    "plot": "rl_zoo3.plots.plot_train",
    "all-plots": "rl_zoo3.plots.all_plots",
    "plot-from-file": "rl_zoo3.plots.plot_from_file",
}
"""Sub-commands and the RL Zoo module each one runs."""

CONFIG_PACKAGES_KEY = "gym_packages"
"""Top-level key of a conf file listing the modules whose import registers the env ids of its entries."""

_USAGE = f"""usage: dvmpc-zoo {{{",".join(COMMANDS)}}} [rl_zoo3 arguments]

Runs RL Zoo's own scripts with DVMPC registered as --algo dvmpc, the env packages of --gym-packages, of `module:Id`
ids and of the conf file's `gym_packages:` imported, and the packaged zoo_configs/<algo>.yml as the default
--conf-file. `dvmpc-zoo <command> -h` lists that command's arguments.
"""


TEMPLATE = "template"
"""Name of the packaged config template (``zoo_configs/template.yml``): a DVMPC entry to copy for a new robot."""


def config_path(algo: str) -> Path | None:
    """The packaged RL Zoo hyperparameter file ``zoo_configs/<algo>.yml``, or ``None`` if there is none.

    Looked up as package data ``sb3_dvmpc/zoo_configs`` (an installed wheel), then in the source tree's top-level
    ``zoo_configs/`` folder (an editable install or a checkout).

    :param algo: RL Zoo algorithm name, e.g. ``"dvmpc"`` or ``"sac"``
    :return: the file's path, or ``None``
    """
    name = f"{algo}.yml"
    packaged = resources.files("sb3_dvmpc").joinpath("zoo_configs", name)
    if packaged.is_file():
        return Path(str(packaged))
    in_tree = Path(__file__).resolve().parent.parent / "zoo_configs" / name
    return in_tree if in_tree.is_file() else None


# The policy_kwargs of the config entry being tuned. RL Zoo's objective replaces the entry's `policy_kwargs` with the
# sampler's wholesale (`kwargs.update(sampled)`), so the sampler merges its MPC knobs into these to keep the entry's
# mode, QP solver, etc. `dvmpc-zoo train` fills it from the same YAML entry and -params that RL Zoo reads.
_base_policy_kwargs: dict[str, Any] = {}

DVMPC_POLICY_KNOBS: tuple[str, ...] = ("horizon", "sqp_iterations")
"""Sampled knobs that belong to ``policy_kwargs`` (the MPC's settings) rather than to the DVMPC constructor."""


def sample_dvmpc_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """Optuna search space for DVMPC over the paper's knobs (RL Zoo's sampler signature).

    The ranges bracket the packaged entries' values (see ``zoo_configs/dvmpc.yml``): ``gamma`` from 0.95 to 0.99 (a
    discount horizon of 20 to 100 steps), the Jacobian penalty ``beta`` a decade either side of 0.1, the horizons the
    entries use (5, 10, 20; the UGV's preview allows 20 at most), one (the real-time iteration) to five SQP iterations
    per step. The MPC mode, QP solver and the symmetry
    augmentation are the config entry's choices and are not tuned.

    :param trial: the Optuna trial
    :param n_actions: size of the action space (unused: the MPC needs no action noise)
    :param n_envs: number of envs (unused)
    :param additional_args: RL Zoo's extra arguments (unused)
    :return: DVMPC constructor arguments
    """
    params = {
        # gamma in [0.95, 0.99]: it also weights the terminal value by gamma^N.
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.01, 0.05, log=True),
        "n_steps": trial.suggest_categorical("n_steps", [1, 3, 5, 10, 20]),
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256]),
        # The paper's Z (env steps between trainings) and the critic updates per training.
        "train_freq": trial.suggest_categorical("train_freq", [1, 2, 4, 8]),
        "gradient_steps": trial.suggest_categorical("gradient_steps", [1, 2, 4, 8]),
        "tau": trial.suggest_float("tau", 1e-3, 5e-2, log=True),
        "beta": trial.suggest_float("beta", 1e-3, 1.0, log=True),
        "weight_decay": trial.suggest_float("weight_decay", 1e-7, 1e-3, log=True),
        "horizon": trial.suggest_categorical("horizon", [5, 10, 20]),
        "sqp_iterations": trial.suggest_categorical("sqp_iterations", [1, 2, 5]),
    }
    trial.set_user_attr("gamma", 1.0 - params["one_minus_gamma"])
    return convert_dvmpc_params(params)


def convert_dvmpc_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Map a trial's raw parameters (as :func:`sample_dvmpc_params` names them) to DVMPC constructor arguments.

    RL Zoo calls this to train with a stored trial's parameters (``--storage ... --study-name ... --trial-id k``).

    :param sampled_params: ``trial.params``
    :return: constructor arguments; the MPC knobs are merged into the config entry's ``policy_kwargs``
    """
    hyperparams = dict(sampled_params)
    if "one_minus_gamma" in hyperparams:
        hyperparams["gamma"] = 1.0 - hyperparams.pop("one_minus_gamma")
    policy_knobs = {name: hyperparams.pop(name) for name in DVMPC_POLICY_KNOBS if name in hyperparams}
    if policy_knobs:
        hyperparams["policy_kwargs"] = {**_base_policy_kwargs, **policy_knobs}
    return hyperparams


def register() -> None:
    """Register DVMPC with RL Zoo (idempotent): ``ALGOS["dvmpc"]``, its Optuna sampler and its converter.

    RL Zoo's modules share these dicts, so entries added here are seen by ``train``, ``enjoy``, ``record_video`` and
    the experiment manager alike.
    """
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    from sb3_dvmpc.dvmpc import DVMPC

    ALGOS["dvmpc"] = DVMPC
    HYPERPARAMS_SAMPLER["dvmpc"] = sample_dvmpc_params
    HYPERPARAMS_CONVERTER["dvmpc"] = convert_dvmpc_params


def build_model(
    algo: str,
    env_id: str,
    log_folder: str | Path,
    *,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    hyperparams: dict[str, Any] | None = None,
    conf_file: str | Path | None = None,
    device: str = "cpu",
) -> BaseAlgorithm:
    """A model built as ``dvmpc-zoo train`` builds it, for training from Python: RL Zoo's own
    ``ExperimentManager.setup_experiment()`` on the conf file's entry (its envs and their monitor files, ``VecNormalize``,
    action noise, schedules and ``policy_kwargs``).

    :param algo: RL Zoo algorithm name, ``"dvmpc"`` included (registered here)
    :param env_id: a registered id, or ``"module:Id"`` (``module`` is imported, as on the command line)
    :param log_folder: RL Zoo's log folder: the monitor files and the run's ``config.yml`` go under it
    :param seed: the model's and the envs' seed
    :param env_kwargs: arguments of the training envs (RL Zoo's ``--env-kwargs``)
    :param hyperparams: entries replacing the conf file's (RL Zoo's ``--hyperparams``)
    :param conf_file: the conf file (default: the packaged ``zoo_configs/<algo>.yml``); its ``gym_packages:`` are
        imported
    :param device: torch device of the model
    :return: the untrained model; ``model.learn(model_total_timesteps)`` trains it
    """
    from rl_zoo3.exp_manager import ExperimentManager

    register()
    conf = Path(conf_file) if conf_file is not None else config_path(algo)
    if conf is None:
        raise FileNotFoundError(f"no conf_file given and no packaged zoo_configs/{algo}.yml")
    for name in _config_packages(conf):
        importlib.import_module(name)
    plain_id = _plain_env_id(env_id)  # RL Zoo looks the id up in gymnasium's registry and names its folders after it
    manager = ExperimentManager(
        argparse.Namespace(algo=algo, env=plain_id), algo, plain_id, str(log_folder), eval_freq=-1,
        hyperparams=hyperparams or None, env_kwargs=env_kwargs, seed=seed, verbose=0, device=device, config=str(conf),
    )  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()):  # it prints the hyperparameters and env_kwargs
        setup = manager.setup_experiment()
    assert setup is not None  # None only when optimising hyperparameters
    return setup[0]


def _conf_file(argv: Sequence[str]) -> Path | None:
    """The conf file RL Zoo will read: the given ``--conf-file``, else the algorithm's packaged one (if any)."""
    given = _option_values(argv, ("-conf", "--conf-file"))
    if given:
        return Path(given[-1][2])
    return config_path(_last_value(argv, ("--algo",), "ppo"))


def _config_packages(path: Path | None) -> list[str]:
    """The modules a YAML conf file names under :data:`CONFIG_PACKAGES_KEY` (a Python or missing file names none)."""
    if path is None or path.suffix not in (".yml", ".yaml") or not path.is_file():
        return []
    packages = _yaml_entries(path).get(CONFIG_PACKAGES_KEY, [])
    return [packages] if isinstance(packages, str) else list(packages)


def _import_env_packages(argv: Sequence[str]) -> None:
    """Import the env packages named by ``--gym-packages`` and by the conf file, so that their ids are registered."""
    for name in (*_gym_packages(argv), *_config_packages(_conf_file(argv))):
        importlib.import_module(name)


def _plain_env_id(env_id: str) -> str:
    """``"module:Id"`` -> import ``module`` (it registers ``Id``) and return ``"Id"``; a plain id is returned as is."""
    if ":" not in env_id:
        return env_id
    module, _, name = env_id.partition(":")
    importlib.import_module(module)
    return name


def _option_values(argv: Sequence[str], names: Sequence[str]) -> list[tuple[str, int, str]]:
    """Where options ``names`` occur in ``argv``: ``(name, index of the value's token, value)``.

    Both ``--opt value`` and ``--opt=value`` are found.
    """
    found = []
    for i, token in enumerate(argv):
        for name in names:
            if token == name and i + 1 < len(argv):
                found.append((name, i + 1, argv[i + 1]))
            elif token.startswith(name + "="):
                found.append((name, i, token[len(name) + 1 :]))
    return found


def _has_option(argv: Sequence[str], names: Sequence[str]) -> bool:
    return any(token == name or token.startswith(name + "=") for token in argv for name in names)


def _last_value(argv: Sequence[str], names: Sequence[str], default: str) -> str:
    found = _option_values(argv, names)
    return found[-1][2] if found else default


def _normalize_env_args(argv: list[str], names: Sequence[str]) -> None:
    """Rewrite every ``module:Id`` env value in place to ``Id``, importing ``module``."""
    for name, value_index, value in _option_values(argv, names):
        plain = _plain_env_id(value)
        argv[value_index] = plain if argv[value_index] == value else f"{name}={plain}"


def _yaml_entries(path: Path) -> dict[str, Any]:
    with path.open() as f:
        return yaml.safe_load(f) or {}


def _config_has_entry(path: Path, env_id: str) -> bool:
    entries = _yaml_entries(path)
    return env_id in entries or "default" in entries


def _no_entry(env_id: str, conf: Path | str) -> str:
    """The message for a conf file without an entry for ``env_id``, pointing at the template."""
    template = config_path(TEMPLATE)
    return (
        f"dvmpc-zoo train: no entry for {env_id} in {conf} (nor a 'default:' one); pass -conf FILE with an entry for "
        f"{env_id}. A template to copy: {template}"
    )


def _rl_zoo_has_entry(algo: str, env_id: str) -> bool:
    """Whether RL Zoo's own hyperparameter file of ``algo`` (its fallback without ``--conf-file``) has the entry."""
    import rl_zoo3

    root = Path(rl_zoo3.__file__).parent
    for folder in (root / "hyperparams", root.parent / "hyperparams"):  # the installed package, or a checkout
        if (folder / f"{algo}.yml").is_file():
            return _config_has_entry(folder / f"{algo}.yml", env_id)
    return False


def _run_packages(argv: Sequence[str]) -> list[str]:
    """The env packages a run needs, in order and once each: ``--gym-packages``, the modules of ``module:Id`` ids and
    the conf file's ``gym_packages:``."""
    modules = [value.partition(":")[0] for _, _, value in _option_values(argv, ("--env",)) if ":" in value]
    return list(dict.fromkeys([*_gym_packages(argv), *modules, *_config_packages(_conf_file(argv))]))


def _set_gym_packages(argv: list[str], packages: Sequence[str]) -> None:
    """Replace every ``--gym-packages`` group in ``argv`` by one that lists ``packages`` (none if empty)."""
    i = 0
    while i < len(argv):
        if argv[i] == "--gym-packages":
            j = i + 1
            while j < len(argv) and not argv[j].startswith("-"):
                j += 1
            del argv[i:j]
        else:
            i += 1
    if packages:
        argv += ["--gym-packages", *packages]


def _saved_run_args(argv: Sequence[str]) -> dict[str, Any]:
    """The ``args.yml`` RL Zoo saved with the run that ``enjoy``/``record-video`` will load (the same folder, algo,
    env and ``--exp-id``, 0 meaning the latest), or ``{}`` if there is none (RL Zoo then reports the missing run)."""
    from huggingface_sb3 import EnvironmentName
    from rl_zoo3.utils import get_latest_run_id

    folder = _last_value(argv, ("-f", "--folder"), "rl-trained-agents")
    algo = _last_value(argv, ("--algo",), "ppo")
    env_name = EnvironmentName(_last_value(argv, ("--env",), "CartPole-v1"))
    exp_id = int(_last_value(argv, ("--exp-id",), "0"))
    if exp_id == 0:
        exp_id = get_latest_run_id(str(Path(folder, algo)), env_name)
    run = Path(folder, algo, f"{env_name}_{exp_id}") if exp_id > 0 else Path(folder, algo)
    path = run / str(env_name) / "args.yml"
    if not path.is_file():
        return {}
    with path.open() as f:
        return dict(yaml.load(f, Loader=yaml.UnsafeLoader) or {})  # RL Zoo writes an OrderedDict


def _import_run_packages(argv: Sequence[str]) -> None:
    """Import the env packages the run was trained with: its ``--gym-packages`` (``dvmpc-zoo train`` lists there the
    conf file's and the ``module:Id`` ones too) and its conf file's ``gym_packages:`` if the file is still there."""
    args = _saved_run_args(argv)
    conf = args.get("conf_file")
    for name in (*(args.get("gym_packages") or []), *_config_packages(Path(conf) if conf else None)):
        importlib.import_module(name)


def _prepare_train(argv: list[str]) -> list[str]:
    """Train arguments with the bridge's defaults filled in (conf file, journal storage, study name)."""
    from huggingface_sb3 import EnvironmentName

    argv = list(argv)
    _import_env_packages(argv)
    env_names = ("--env",)
    packages = _run_packages(argv)
    _normalize_env_args(argv, env_names)
    _set_gym_packages(argv, packages)  # RL Zoo records them in the run's args.yml, where enjoy finds them again
    # The defaults are RL Zoo's own.
    algo = _last_value(argv, ("--algo",), "ppo")
    env_id = _last_value(argv, env_names, "CartPole-v1")

    if not _has_option(argv, ("-conf", "--conf-file")):
        packaged = config_path(algo)
        if packaged is not None and _config_has_entry(packaged, env_id):
            argv += ["--conf-file", str(packaged)]
        elif not _rl_zoo_has_entry(algo, env_id):
            raise SystemExit(_no_entry(env_id, packaged if packaged is not None else f"zoo_configs/{algo}.yml (not packaged)"))
    else:
        given = Path(_option_values(argv, ("-conf", "--conf-file"))[-1][2])
        # A missing file is left for RL Zoo to report (it names the path); a YAML file without the entry is said here.
        if given.suffix in (".yml", ".yaml") and given.is_file() and not _config_has_entry(given, env_id):
            raise SystemExit(_no_entry(env_id, given))

    if algo == "dvmpc":
        _base_policy_kwargs.clear()
        _base_policy_kwargs.update(_entry_policy_kwargs(argv, env_id))

    # Tuning, and training with a stored trial's parameters (--trial-id), use the same default study.
    if _has_option(argv, ("-optimize", "--optimize-hyperparameters", "--trial-id")):
        env_name = EnvironmentName(env_id)
        if not _has_option(argv, ("--storage",)):
            log_folder = _last_value(argv, ("-f", "--log-folder"), "logs")
            argv += ["--storage", str(Path(log_folder) / algo / f"{env_name}_optuna.log")]
        if not _has_option(argv, ("--study-name",)):
            # A fixed name, so that re-runs and other workers on the same storage join the same study.
            argv += ["--study-name", f"{algo}_{env_name}"]
    return argv


def _entry_policy_kwargs(argv: list[str], env_id: str) -> dict[str, Any]:
    """The ``policy_kwargs`` that RL Zoo will read for ``env_id``: the YAML entry's, unless ``-params`` overrides them.

    Only YAML conf files are read (a Python config gives ``{}``, and tuned MPC knobs then stand alone).
    """
    import rl_zoo3.exp_manager
    from rl_zoo3.utils import StoreDict

    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("-conf", "--conf-file", type=str)
    parser.add_argument("-params", "--hyperparams", type=str, nargs="+", action=StoreDict)
    known, _ = parser.parse_known_args(argv)
    policy_kwargs: Any = {}
    # A missing file is left for RL Zoo to report.
    if known.conf_file is not None and known.conf_file.endswith((".yml", ".yaml")) and Path(known.conf_file).is_file():
        with open(known.conf_file) as f:
            entries = yaml.safe_load(f) or {}
        entry = entries.get(env_id, entries.get("default", {}))
        policy_kwargs = entry.get("policy_kwargs", {})
    if known.hyperparams and "policy_kwargs" in known.hyperparams:
        policy_kwargs = known.hyperparams["policy_kwargs"]
    if isinstance(policy_kwargs, str):
        # RL Zoo evaluates this string in its experiment manager's namespace; do the same.
        policy_kwargs = eval(policy_kwargs, vars(rl_zoo3.exp_manager))
    return dict(policy_kwargs)


def _gym_packages(argv: Sequence[str]) -> list[str]:
    """The modules named after ``--gym-packages`` (RL Zoo imports them too; the bridge needs them before it does)."""
    packages: list[str] = []
    for i, token in enumerate(argv):
        if token == "--gym-packages":
            for value in argv[i + 1 :]:
                if value.startswith("-"):
                    break
                packages.append(value)
    return packages


def _render_modes(env_id: str) -> list[str]:
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    entry_point = gym.spec(env_id).entry_point
    creator = load_env_creator(entry_point) if isinstance(entry_point, str) else entry_point
    return list(getattr(creator, "metadata", {}).get("render_modes", []))


def _prepare_replay(argv: list[str], command: str) -> list[str]:
    """Enjoy / record-video arguments with plain env ids; ``enjoy`` of an env without a window gets ``--no-render``."""
    argv = list(argv)
    _import_env_packages(argv)
    _normalize_env_args(argv, ("--env",))
    _import_run_packages(argv)
    if command == "enjoy" and not _has_option(argv, ("--no-render",)):
        env_id = _last_value(argv, ("--env",), "CartPole-v1")
        if "human" not in _render_modes(env_id):
            # RL Zoo's enjoy would ask for render_mode="human", which these envs refuse; `record-video` gives the picture.
            print(f"dvmpc-zoo enjoy: {env_id} has no 'human' render mode; replaying with --no-render")
            argv.append("--no-render")
    return argv


def _prepare_plot(argv: list[str], command: str) -> tuple[list[str], str | None]:
    """Plot arguments with env ids in RL Zoo's folder form (``UGV/X-v0`` -> ``UGV-X-v0``).

    ``plot`` (RL Zoo's ``plot_train``, which only shows its figure) also takes ``-o FILE``, returned separately; the
    other plot scripts have their own ``-o``.
    """
    from huggingface_sb3 import EnvironmentName

    argv = list(argv)
    output = None
    if command == "plot" and ("-o" in argv or "--output" in argv):
        i = argv.index("-o") if "-o" in argv else argv.index("--output")
        if i + 1 >= len(argv):
            raise SystemExit("dvmpc-zoo plot: -o/--output needs a file name")
        output = argv[i + 1]
        del argv[i : i + 2]
    in_envs = False
    for i, token in enumerate(argv):
        if token in ("-e", "--env"):
            in_envs = True
        elif token.startswith("-"):
            in_envs = False
        elif in_envs:
            argv[i] = str(EnvironmentName(token))
    return argv, output


def _run(module: str, prog: str, argv: list[str], entry: str | None = None) -> None:
    """Run an RL Zoo script with ``argv`` as its command line: call ``entry`` if given, else run the module as main."""
    saved = sys.argv
    sys.argv = [prog, *argv]
    try:
        if entry is None:
            runpy.run_module(module, run_name="__main__", alter_sys=False)
        else:
            fn: Callable[[], Any] = getattr(importlib.import_module(module), entry)
            fn()
    finally:
        sys.argv = saved


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry ``dvmpc-zoo``: ``dvmpc-zoo <train|enjoy|record-video|plot|all-plots|plot-from-file> [args]``.

    :param argv: the arguments after the program name (default: ``sys.argv[1:]``)
    """
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_USAGE)
        return
    command = args[0].replace("_", "-")
    rest = args[1:]
    if command not in COMMANDS:
        raise SystemExit(f"dvmpc-zoo: unknown command {args[0]!r}; choose one of {', '.join(COMMANDS)}")
    prog = f"dvmpc-zoo {command}"
    module = COMMANDS[command]

    if command == "train":
        register()
        _run(module, prog, _prepare_train(rest), entry="train")
    elif command == "enjoy":
        register()
        _run(module, prog, _prepare_replay(rest, command), entry="enjoy")
    elif command == "record-video":
        register()
        _run(module, prog, _prepare_replay(rest, command))
    else:
        plot_args, output = _prepare_plot(rest, command)
        if output is not None:
            import matplotlib

            # A file is wanted, not a window: a non-interactive backend keeps plt.show() from blocking.
            matplotlib.use("Agg")
        try:
            importlib.import_module("seaborn")
        except ImportError as e:
            raise SystemExit(
                f"dvmpc-zoo {command}: RL Zoo's plots need seaborn (`pip install seaborn`, or rl_zoo3[plots])"
            ) from e
        _run(module, prog, plot_args, entry=module.rsplit(".", 1)[1])
        if output is not None:
            from matplotlib import pyplot as plt

            plt.gcf().savefig(output)
            print(f"Saved {output}")


if __name__ == "__main__":
    main()
