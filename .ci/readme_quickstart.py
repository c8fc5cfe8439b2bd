"""The README's runnable examples for CI: print one, or check what it printed against the figures the README states.

``readme_quickstart.py README.md`` prints the quickstart: the first ```python block after the "## Quickstart" heading
(at most 10 lines); ``--section "Bring your own robot" --max-lines 40`` takes that section's first block instead.
``readme_quickstart.py README.md --check PRINTED`` reads the block's output from the file PRINTED and compares every
labelled figure with the README's: each ``print("LABEL", ...)`` of the block prints one line ``LABEL (mean, std)``,
and the paragraph after the block states ``LABEL -0.28``; the means must agree to 2 decimals. Standard library
only: CI runs it with the system's Python.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from pathlib import Path


def sections(text: str, readme: str, heading: str = "Quickstart", max_lines: int = 10) -> tuple[str, str]:
    """The code of the section's first ```python block and the paragraph that follows it (up to the next blank
    line)."""
    if f"\n## {heading}" not in text:
        sys.exit(f"{readme}: no '## {heading}' section")
    section = text.split(f"\n## {heading}", 1)[1]
    block = re.search(r"```python\n(.*?)```\n", section, re.S)
    if block is None:
        sys.exit(f"{readme}: no ```python block under '## {heading}'")
    code = block.group(1)
    if len(code.strip().splitlines()) > max_lines:
        sys.exit(f"{readme}: the '{heading}' example has {len(code.strip().splitlines())} lines; it should fit in "
                 f"{max_lines}")
    paragraph = section[block.end() :].lstrip("\n").split("\n\n", 1)[0]
    return code, paragraph


def stated_figures(code: str, paragraph: str, readme: str) -> dict[str, str]:
    """``{LABEL: figure as written}`` for every label the code prints, from the README's paragraph."""
    labels = re.findall(r'print\(\s*"(\w+)\s*"', code)
    if not labels:
        sys.exit(f"{readme}: the quickstart prints no labelled figure (print(\"LABEL\", ...))")
    figures = {}
    for label in labels:
        found = re.search(rf"(?<![\w-]){label} (-?\d+\.\d+)", paragraph)
        if found is None:
            sys.exit(f"{readme}: the paragraph after the quickstart states no figure for {label} ('{label} -0.28')")
        figures[label] = found.group(1)
    return figures


def printed_means(output: str, labels: list[str]) -> dict[str, float]:
    """``{LABEL: mean}`` from the quickstart's output lines ``LABEL (mean, std)`` (numpy scalars' reprs allowed)."""
    means = {}
    for line in output.splitlines():
        label, _, rest = line.strip().partition(" ")
        if label in labels and label not in means:
            value = ast.literal_eval(re.sub(r"np\.\w+\(([^()]*)\)", r"\1", rest.strip()))
            means[label] = float(value[0] if isinstance(value, tuple) else value)
    return means


def check(figures: dict[str, str], means: dict[str, float]) -> list[str]:
    """The disagreements, as messages (none: the README states what the quickstart prints)."""
    problems = []
    for label, stated in figures.items():
        if label not in means:
            problems.append(f"{label}: the quickstart printed no line '{label} (mean, std)'")
        elif f"{means[label]:.2f}" != f"{float(stated):.2f}":
            problems.append(f"{label}: the README states {stated}, the quickstart printed {means[label]:.6g}")
    return problems


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("readme")
    parser.add_argument("--section", default="Quickstart", help="the heading (after '## ') whose first block is run")
    parser.add_argument("--max-lines", type=int, default=10)
    parser.add_argument("--check", metavar="PRINTED", help="compare the figures printed into this file with the README's")
    args = parser.parse_args(argv)
    code, paragraph = sections(Path(args.readme).read_text(), args.readme, args.section, args.max_lines)
    if args.check is None:
        print(code)
        return
    figures = stated_figures(code, paragraph, args.readme)
    problems = check(figures, printed_means(Path(args.check).read_text(), list(figures)))
    if problems:
        sys.exit(f"{args.readme}: the '{args.section}' figures disagree with the README:\n  " + "\n  ".join(problems))
    print(f"README '{args.section}' figures agree to 2 decimals: {', '.join(f'{k} {v}' for k, v in figures.items())}")


if __name__ == "__main__":
    main(sys.argv[1:])
