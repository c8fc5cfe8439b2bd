"""CI's quickstart check (``.ci/readme_quickstart.py``): the README's stated figures against what the block prints."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / ".ci" / "readme_quickstart.py"
PRINTED = "TDMPC (np.float64(-0.40132), np.float64(0.0))\nDMPC  (np.float64(-1.385603), np.float64(0.0))\n"


def load_script():
    spec = importlib.util.spec_from_file_location("readme_quickstart", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_readme_states_a_figure_for_every_printed_label() -> None:
    script = load_script()
    code, paragraph = script.sections((ROOT / "README.md").read_text(), "README.md")
    assert 'print("TDMPC"' in code and 'print("DMPC "' in code
    assert script.stated_figures(code, paragraph, "README.md") == {"TDMPC": "-0.40", "DMPC": "-1.39"}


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
    # As CI runs it: exit status 0 when the README agrees, 1 with the disagreement named.
    good, bad = tmp_path / "good.txt", tmp_path / "bad.txt"
    good.write_text(PRINTED)
    bad.write_text(PRINTED.replace("-1.385603", "-2.03"))
    run = [sys.executable, str(SCRIPT), str(ROOT / "README.md"), "--check"]
    assert subprocess.run([*run, str(good)], capture_output=True, text=True).returncode == 0
    failed = subprocess.run([*run, str(bad)], capture_output=True, text=True)
    assert failed.returncode == 1 and "DMPC: the README states -1.39, the quickstart printed -2.03" in failed.stderr


def test_the_robot_example_fits_and_states_its_figures() -> None:
    script = load_script()
    code, paragraph = script.sections((ROOT / "README.md").read_text(), "README.md", "Bring your own robot", 40)
    assert "class PendulumModel" in code and "prediction_model" in code
    figures = script.stated_figures(code, paragraph, "README.md")
    assert set(figures) == {"tdmpc", "naive"} and float(figures["tdmpc"]) > float(figures["naive"])
