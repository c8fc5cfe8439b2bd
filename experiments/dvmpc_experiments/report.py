"""What every experiment writes under ``OUT/<experiment>/``: ``<experiment>.json``, its figures and ``<experiment>.md``;
and the tagged results of the benchmarks (:func:`write_tagged`), summaries to read and diff beside their per-run
records compressed."""

from __future__ import annotations

import gzip
import io
import json
import math
import os
import uuid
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


DETAILS = "episodes"
"""The key of an experiment's per-episode results, written apart from its summary by :func:`write`."""


def write(out: Path, name: str, summary: dict[str, Any], markdown: str) -> Path:
    """Write ``<name>.json`` (the summary) and ``<name>.md`` (the tables) into ``out / name``, and the summary's
    per-episode results (its ``"episodes"``, if any) to ``<name>_episodes.json.gz`` beside them: what a reader diffs
    stays small, and nothing is lost. The folder."""
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    if DETAILS in summary:
        write_json(folder / f"{name}_{DETAILS}.json.gz", summary[DETAILS])
        summary = {k: v for k, v in summary.items() if k != DETAILS}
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
    bytes) through a temporary file of this process's own, so that a reader (or a killed run) never sees half a file,
    and two writers of one record (a retried task on a cluster's shared folder) never write into each other's."""
    text = json.dumps(jsonable(data))
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    if path.suffix == ".gz":
        _write_gzip(tmp, text)
    else:
        tmp.write_text(text)
    tmp.replace(path)


def _write_gzip(path: Path, text: str) -> None:
    """``text`` gzipped into ``path`` with neither a time stamp nor a file name in the header: the same text, the same
    bytes, whatever temporary name it was written under."""
    with open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as f:
        f.write(text.encode())


RECORDS = "runs"
"""The key of an entry's per-run records, kept apart from its summary by :func:`write_tagged`."""
RECORD_DIGITS = 6
"""Significant digits of the per-run records' floats: more than any figure made from them prints."""
HEAVY: tuple[str, ...] = (RECORDS, "baselines")
"""An entry's keys that go to the records file: the per-run records and the yardsticks' per-episode results."""


def records_path(path: Path) -> Path:
    """The per-run records beside a tagged results file: ``learning.json`` -> ``learning_runs.jsonl.gz``."""
    return path.with_name(f"{path.stem}_{RECORDS}.jsonl.gz")


def _read_records(path: Path) -> dict[str, dict[str, Any]]:
    if not path.exists():
        return {}
    with gzip.open(path, "rt") as f:
        return {line["tag"]: {k: v for k, v in line.items() if k != "tag"} for line in map(json.loads, f) if line}


def read_tagged(path: Path, records: bool = True) -> dict[str, dict[str, Any]]:
    """The entries of a tagged results file (``tag -> {"config", "summary", ...}``), each with its :data:`HEAVY` keys
    (its per-run records under ``"runs"``, its yardsticks' episodes under ``"baselines"``) if ``records`` (from
    :func:`records_path`; an entry written before the split keeps its own)."""
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    if records:
        for tag, heavy in _read_records(records_path(path)).items():
            if tag in data:
                data[tag].update(heavy)
    return data


def write_tagged(path: Path, tag: str, entry: dict[str, Any]) -> None:
    """Merge ``entry`` under ``tag`` into a tagged results file: its summary (everything but :data:`HEAVY`) into the
    JSON file a reader diffs, indented and key by key as before; its per-run records and per-episode yardsticks as one
    line of the gzipped JSON Lines file beside it (to :data:`RECORD_DIGITS`), which git stores in a fraction of the
    space. Other tags are kept."""
    data = read_tagged(path)
    data[tag] = jsonable(entry)
    path.parent.mkdir(parents=True, exist_ok=True)
    summaries = {t: {k: v for k, v in e.items() if k not in HEAVY} for t, e in data.items()}
    heavy = {t: {k: significant(e[k], RECORD_DIGITS) for k in HEAVY if k in e} for t, e in data.items()}
    lines = [json.dumps({"tag": t, **h}, default=str) for t, h in heavy.items() if h]
    tmp = records_path(path).with_suffix(".tmp")
    _write_gzip(tmp, "\n".join(lines) + "\n")  # the same records give the same bytes
    tmp.replace(records_path(path))
    path.write_text(json.dumps(summaries, indent=1, default=str))


def significant(x: Any, digits: int = 3) -> Any:
    """``x`` (nested lists and dicts) with every float rounded to ``digits`` significant digits: for what is only
    plotted (value surfaces, traces), whose full precision would be most of a record's size and none of its figures."""
    if isinstance(x, dict):
        return {k: significant(v, digits) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        x = x.tolist()
    if isinstance(x, (list, tuple)):
        return [significant(v, digits) for v in x]
    if isinstance(x, (float, np.floating)) and math.isfinite(x):
        return float(f"{float(x):.{digits}g}")
    return jsonable(x)


def save_figure(fig: Any, path: Path, dpi: int = 110) -> None:
    """Save a matplotlib figure as a PNG of at most 256 colours (a line plot or a colour map needs no more): a palette
    image is a fraction of matplotlib's true-colour file, so that the committed figures stay small."""
    from PIL import Image

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    image = Image.open(buffer).convert("RGB")
    image.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(path, optimize=True)
