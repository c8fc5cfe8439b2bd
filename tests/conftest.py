"""Shared test settings."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(autouse=True)
def _sb3_logs_in_tmp_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # SB3's logger makes a directory even for stdout-only logging, in the system's temp dir unless SB3_LOGDIR says
    # otherwise: keep every file a test writes under its tmp_path.
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3_logs"))
