"""The one store of finished runs, content-keyed, that every experiment and benchmark trains into and reads from.

A run has a name (``dvmpc_dense``), a seed, and a key: everything its result depends on, as JSON (the spec, the env's
arguments, the package defaults it relied on). Its record, a JSON object, is stored as
``<root>/<name>_seed<k>.<digest>.json.gz``, where ``digest`` is the first 12 hex digits of the SHA-256 of the key's
canonical JSON, and it holds its key. So:

* a changed spec is a new run, in a new file; the old record is kept, and found again if the spec changes back;
* a batch that was stopped resumes: what is stored is not run again;
* runs of separate experiments, or of separate variants of one, share a folder without overwriting one another;
* a run's other files (a model's zip, RL Zoo's logs) go beside its record (:meth:`RunStore.beside`).

A record is written last, atomically (:func:`~dvmpc_experiments.report.write_json`): a record in the store is a whole
run. A run that reports progress writes a partial record (``.partial.json.gz``) as it goes, which
``partial=True`` reads, e.g. to report on runs still training.

Records stored before the digests, ``<name>_seed<k>.json`` or ``.json.gz`` (and ``<name>.json`` for a seedless
one), are found too when their stored key matches: they are reused as they are, not renamed. Whether a stored key
matches is the store's ``match``: by default :func:`compatible`, which is equality, except that a key holding the
package's defaults (:func:`package_defaults`) stays valid when the package gains an option.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dvmpc_experiments.report import jsonable, read_json, write_json
from dvmpc_experiments.scheduler import Done, Scheduler
from sb3_dvmpc import DVMPC, MpcPolicy


def digest(key: Any) -> str:
    """The first 12 hex digits of the SHA-256 of ``key``'s canonical JSON (sorted keys, numpy values as Python's)."""
    text = json.dumps(jsonable(key), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def canonical(key: Any) -> Any:
    """``key`` as it reads back from a record (tuples as lists, numpy values as Python's): what a stored key is
    compared with."""
    return json.loads(json.dumps(jsonable(key), default=str))


def package_defaults() -> dict[str, Any]:
    """The defaults of ``DVMPC`` and ``MpcPolicy`` that a config entry may leave out (the plain values: numbers,
    strings, None), so that a changed package default, such as the gate's, reruns the runs that relied on it. A new
    option comes with a default that keeps the old behaviour, so a run stored before it existed stays valid
    (:func:`compatible`). A key that holds them, under ``"defaults"``, ties a run to them."""
    out = {}
    for cls in (DVMPC, MpcPolicy):
        params = inspect.signature(cls.__init__).parameters.values()
        plain = (bool, int, float, str, type(None))
        out[cls.__name__] = {p.name: p.default for p in params if p.default is not p.empty and isinstance(p.default, plain)}
    return out


FIRST_DEFAULTS: dict[str, dict[str, Any]] = {"DVMPC": {"gate_confirm_episodes": 0}}
"""The first defaults of options whose default has changed since: a run signed before such an option existed ran with
its first default, not with today's."""


def compatible(stored_sig: Any, sig: Any) -> bool:
    """Whether a run stored with ``stored_sig`` was made as one with ``sig`` would be: the same key once the package
    defaults that ``stored_sig`` does not name are set aside (see :func:`_as_stored`); plain equality for a key without
    ``"defaults"``."""
    ran_with = _with_first_defaults(stored_sig)
    return ran_with == _as_stored(sig, ran_with)


def _as_stored(sig: dict[str, Any], stored_sig: Any) -> dict[str, Any]:
    """``sig`` without the package defaults that ``stored_sig`` does not name: an option added since a run was stored
    has, by the package's rule for new options, the default that keeps the behaviour the run was made with (unless
    that default has changed since, :data:`FIRST_DEFAULTS`, which :func:`compatible` fills in first)."""
    if not isinstance(stored_sig, dict) or "defaults" not in sig or not isinstance(stored_sig.get("defaults"), dict):
        return sig
    known = stored_sig["defaults"]
    defaults = {cls: {k: v for k, v in values.items() if k in known.get(cls, {})} for cls, values in sig["defaults"].items()}
    return {**sig, "defaults": defaults}


def _with_first_defaults(stored_sig: Any) -> Any:
    """``stored_sig`` with the :data:`FIRST_DEFAULTS` it does not name: what a run signed before them ran with."""
    if not isinstance(stored_sig, dict) or not isinstance(stored_sig.get("defaults"), dict):
        return stored_sig
    defaults = {cls: {**FIRST_DEFAULTS.get(cls, {}), **values} for cls, values in stored_sig["defaults"].items()}
    return {**stored_sig, "defaults": defaults}


_NAME = re.compile(r"^[A-Za-z0-9_.+=@,-]+$")


@dataclass(frozen=True)
class RunStore:
    """Finished runs under ``root`` (see the module).

    :param root: the store's folder (made on the first write)
    :param key_field: the record's field that holds its key (``"key"``; the cart-pole's records call it
        ``"signature"``)
    :param match: ``match(stored_key, key)``: whether a stored record was made with ``key`` (the stored key as read
        back; ``key`` as :func:`canonical` gives it). Default: :func:`compatible`. A module-level function, so that a
        store travels to the worker that trains a run.
    """

    root: Path
    key_field: str = "key"
    match: Callable[[Any, Any], bool] = compatible

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @staticmethod
    def _check(name: str) -> None:
        if not _NAME.match(name) or re.search(r"_seed\d", name):
            raise ValueError(f"run name {name!r} is not allowed: use letters, digits and _ . + = @ , - (and no '_seed<k>').")

    def stem(self, name: str, key: Any, seed: int | None) -> Path:
        """The path without suffix that a run's record and its other files share: ``<root>/<name>_seed<k>.<digest>``
        (``<root>/<name>.<digest>`` without a seed)."""
        self._check(name)
        label = name if seed is None else f"{name}_seed{seed}"
        return self.root / f"{label}.{digest(key)}"

    def beside(self, name: str, key: Any, seed: int | None, suffix: str) -> Path:
        """A file of this run beside its record: :meth:`stem` plus ``suffix`` (``".zip"``: its model; ``"_zoo"``: a
        folder). Not ``stem.with_suffix``, which would drop the digest."""
        stem = self.stem(name, key, seed)
        return stem.with_name(stem.name + suffix)

    def path(self, name: str, key: Any, seed: int | None, partial: bool = False) -> Path:
        """Where the record of this run goes (its partial record, with ``partial``)."""
        return self.beside(name, key, seed, ".partial.json.gz" if partial else ".json.gz")

    def locate(self, name: str, key: Any, seed: int | None, partial: bool = False) -> Path | None:
        """The stored record of this run, or ``None``: its keyed file, else another record of the same name and seed
        whose key matches (one keyed before the package gained an option, or stored before the digests)."""
        keyed = self.path(name, key, seed, partial)
        label = name if seed is None else f"{name}_seed{seed}"
        ending = ".partial.json" if partial else ".json"
        pattern = re.compile(rf"^{re.escape(label)}\.[0-9a-f]{{12}}{re.escape(ending)}\.gz$")
        others = sorted(p for p in self.root.glob(f"{label}.*{ending}.gz") if pattern.match(p.name) and p != keyed)
        wanted = canonical(key)
        for path in [keyed, *others, *(self.root / f"{label}{ending}{gz}" for gz in (".gz", ""))]:
            if path.exists():
                record = read_json(path)
                if isinstance(record, dict) and self.match(record.get(self.key_field), wanted):
                    return path
        return None

    def get(self, name: str, key: Any, seed: int | None = None, partial: bool = False) -> dict[str, Any] | None:
        """The stored record of this run (see :meth:`locate`), or ``None``."""
        path = self.locate(name, key, seed, partial)
        return None if path is None else read_json(path)

    def put(self, name: str, key: Any, seed: int | None, record: dict[str, Any], partial: bool = False) -> Path:
        """Store ``record`` (with its key, under :attr:`key_field`) as this run's, atomically; a complete record
        removes the run's partial one. Its path."""
        path = self.path(name, key, seed, partial)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, {**record, self.key_field: key})
        if not partial:
            self.path(name, key, seed, partial=True).unlink(missing_ok=True)
        return path

    def records(self, name: str) -> list[dict[str, Any]]:
        """Every complete stored record named ``name``, whatever its key, one per seed in seed order (a keyed record
        before one stored without a digest). Several keyed records of one seed are ambiguous: an error, which names
        them."""
        pattern = re.compile(rf"^{re.escape(name)}_seed(\d+)(\.[0-9a-f]{{12}})?\.json(\.gz)?$")
        found: dict[int, dict[bool, list[Path]]] = {}
        for path in sorted(self.root.glob(f"{name}_seed*.json*")):
            m = pattern.match(path.name)
            if m:
                found.setdefault(int(m[1]), {True: [], False: []})[m[2] is not None].append(path)
        out = []
        for seed in sorted(found):
            keyed, legacy = found[seed][True], found[seed][False]
            if len(keyed) > 1:
                raise ValueError(f"run {name!r} seed {seed} has {len(keyed)} stored keys ({[p.name for p in keyed]}); "
                                 f"read the one you want with RunStore.get.")  # fmt: skip
            # .gz before .json: the compressed copy of a record that was once written plain
            out.append(read_json((keyed or sorted(legacy, key=lambda p: p.suffix != ".gz"))[0]))
        return out

    def submit(self, pool: Scheduler, name: str, key: Any, seed: int, fn: Callable[..., dict[str, Any]], *args: Any,
               fresh: bool = False) -> Any:  # fmt: skip
        """This run's record without its key, as a future (``result()``): the stored record, or else (and with
        ``fresh``) ``fn(*args, seed)`` started on the scheduler and stored as it ends. Submit a batch's runs first,
        then wait for them, so that the scheduler keeps every worker busy."""
        stored = None if fresh else self.get(name, key, seed)
        if stored is not None:
            return Done({k: v for k, v in stored.items() if k != self.key_field})
        return pool.submit(_run_and_put, self, name, key, seed, fn, args)

    def run(self, pool: Scheduler, name: str, key: Any, seeds: Iterable[int], fn: Callable[..., dict[str, Any]],
            *args: Any, fresh: bool = False) -> list[dict[str, Any]]:  # fmt: skip
        """Every seed's record, in the order of ``seeds`` (see :meth:`submit`): the stored ones as they are, and
        ``fn(*args, seed)`` on the scheduler for the others, each stored as it ends."""
        futures = [self.submit(pool, name, key, seed, fn, *args, fresh=fresh) for seed in seeds]
        return [f.result() for f in futures]


def _run_and_put(store: RunStore, name: str, key: Any, seed: int, fn: Callable[..., dict[str, Any]], args: tuple) -> dict:
    """``fn(*args, seed)``, stored under ``key``: one task of :meth:`RunStore.submit`."""
    record = fn(*args, seed)
    store.put(name, key, seed, record)
    return record
