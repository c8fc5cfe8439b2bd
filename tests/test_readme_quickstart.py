"""CI's quickstart check (``.ci/readme_quickstart.py``): the README's stated figures against what the block prints."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / ".ci" / "readme_quickstart.py"
PRINTED = "TDMPC (np.float64(-0.40132), np.float64(0.0))\nDMPC  (np.float64(-1.385603), np.float64(0.0))\n"
"""What the quickstart prints, in numpy 2's repr; the parse and the comparison are checked on these hand-set figures."""


def load_script():
    spec = importlib.util.spec_from_file_location("readme_quickstart", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def readme_figures() -> dict[str, str]:
    script = load_script()
    code, paragraph = script.sections((ROOT / "README.md").read_text(), "README.md")
    assert 'print("TDMPC"' in code and 'print("DMPC "' in code
    return script.stated_figures(code, paragraph, "README.md")


def test_the_readme_states_a_figure_for_every_printed_label() -> None:
    figures = readme_figures()
    assert set(figures) == {"TDMPC", "DMPC"}
    assert all(re.fullmatch(r"-?\d+\.\d\d", value) for value in figures.values()), figures


def test_the_check_compares_to_two_decimals(tmp_path: Path) -> None:
    script = load_script()
    figures = {"TDMPC": "-0.40", "DMPC": "-1.39"}
    means = script.printed_means(PRINTED, list(figures))
    assert means == {"TDMPC": -0.40132, "DMPC": -1.385603}
    assert script.check(figures, means) == []
    assert script.check(figures, {"TDMPC": -0.62, "DMPC": -1.385603}) == [
        "TDMPC: the README states -0.40, the quickstart printed -0.62"
    ]
    assert script.check(figures, {"TDMPC": -0.40}) == ["DMPC: the quickstart printed no line 'DMPC (mean, std)'"]


def test_ci_checks_the_printed_figures_against_the_readme(tmp_path: Path) -> None:
    # As CI runs it, on the README's own figures: exit status 0 when a print rounds to them (a third of a last digit
    # off), 1 with the disagreement named when one is off by 0.5.
    figures = {label: float(value) for label, value in readme_figures().items()}
    printed = lambda tdmpc, dmpc: PRINTED.replace("-0.40132", str(tdmpc)).replace("-1.385603", str(dmpc))  # noqa: E731
    good, bad = tmp_path / "good.txt", tmp_path / "bad.txt"
    good.write_text(printed(figures["TDMPC"] + 0.003, figures["DMPC"] - 0.003))
    bad.write_text(printed(figures["TDMPC"], figures["DMPC"] - 0.5))
    run = [sys.executable, str(SCRIPT), str(ROOT / "README.md"), "--check"]
    assert subprocess.run([*run, str(good)], capture_output=True, text=True).returncode == 0
    failed = subprocess.run([*run, str(bad)], capture_output=True, text=True)
    stated, wrong = f"{figures['DMPC']:.2f}", f"{figures['DMPC'] - 0.5:.2f}"
    assert failed.returncode == 1 and f"DMPC: the README states {stated}, the quickstart printed {wrong}" in failed.stderr


def test_the_robot_example_fits_and_states_its_figures() -> None:
    script = load_script()
    code, paragraph = script.sections((ROOT / "README.md").read_text(), "README.md", "Bring your own robot", 40)
    assert "class PendulumModel" in code and "prediction_model" in code
    figures = script.stated_figures(code, paragraph, "README.md")
    assert set(figures) == {"tdmpc", "naive"} and float(figures["tdmpc"]) > float(figures["naive"])
