"""What every experiment writes under ``OUT/<experiment>/``: ``<experiment>.json``, its figures and ``<experiment>.md``;
and the tagged results of the benchmarks (:func:`write_tagged`), summaries to read and diff beside their per-run
records compressed."""

from __future__ import annotations

import gzip
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def jsonable(x: Any) -> Any:
    """``x`` with numpy values as Python ones and non-finite floats as None (JSON has neither)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def mean_std(values: Sequence[float], digits: int = 2) -> str:
    """``mean ± std`` over seeds (just the value for one seed)."""
    v = np.asarray(values, dtype=float)
    if len(v) == 1:
        return f"{v[0]:.{digits}f}"
    return f"{v.mean():.{digits}f} ± {v.std():.{digits}f}"


def write(out: Path, name: str, summary: dict[str, Any], markdown: str) -> Path:
    """Write ``<name>.json`` (the summary) and ``<name>.md`` (the tables) into ``out / name``; the folder."""
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.json").write_text(json.dumps(jsonable(summary), indent=1))
    (folder / f"{name}.md").write_text(markdown.rstrip() + "\n")
    return folder


def read_json(path: Path) -> Any:
    """A JSON file, gzipped if its name ends in ``.gz``."""
    if path.suffix == ".gz":
        with gzip.open(path, "rt") as f:
            return json.load(f)
    return json.loads(path.read_text())


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON (gzipped if the name ends in ``.gz``, with no time stamp, so the same data give the same
    bytes) through a temporary file, so that a reader (or a killed run) never sees half a file."""
    text = json.dumps(jsonable(data))
    tmp = path.with_name(path.name + ".tmp")
    if path.suffix == ".gz":
        with gzip.GzipFile(tmp, "wb", mtime=0) as f:
            f.write(text.encode())
    else:
        tmp.write_text(text)
    tmp.replace(path)


RECORDS = "runs"
"""The key of an entry's per-run records, kept apart from its summary by :func:`write_tagged`."""


def records_path(path: Path) -> Path:
    """The per-run records beside a tagged results file: ``learning.json`` -> ``learning_runs.jsonl.gz``."""
    return path.with_name(f"{path.stem}_{RECORDS}.jsonl.gz")


def _read_records(path: Path) -> dict[str, Any]:
    if not path.exists():
        return {}
    with gzip.open(path, "rt") as f:
        return {line["tag"]: line[RECORDS] for line in map(json.loads, f) if line}


def read_tagged(path: Path, records: bool = True) -> dict[str, dict[str, Any]]:
    """The entries of a tagged results file (``tag -> {"config", "summary", ...}``), each with its per-run records
    under ``"runs"`` if ``records`` (from :func:`records_path`; an entry written before the split keeps its own)."""
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    if records:
        for tag, runs in _read_records(records_path(path)).items():
            if tag in data:
                data[tag][RECORDS] = runs
    return data


def write_tagged(path: Path, tag: str, entry: dict[str, Any]) -> None:
    """Merge ``entry`` under ``tag`` into a tagged results file: its summary (everything but ``"runs"``) into the JSON
    file a reader diffs, indented and key by key as before; its per-run records (curves, per-episode results) as one
    line of the gzipped JSON Lines file beside it, which git stores in a fifth of the space. Other tags are kept."""
    data = read_tagged(path)
    data[tag] = jsonable(entry)
    path.parent.mkdir(parents=True, exist_ok=True)
    summaries = {t: {k: v for k, v in e.items() if k != RECORDS} for t, e in data.items()}
    lines = [json.dumps({"tag": t, RECORDS: e[RECORDS]}, default=str) for t, e in data.items() if RECORDS in e]
    tmp = records_path(path).with_suffix(".tmp")
    with gzip.GzipFile(tmp, "wb", mtime=0) as f:  # mtime 0: the same records give the same bytes
        f.write(("\n".join(lines) + "\n").encode())
    tmp.replace(records_path(path))
    path.write_text(json.dumps(summaries, indent=1, default=str))
