"""Properties of the packages' source: ``sb3_dvmpc`` stays robot-agnostic, the robot packages ``ugv_envs`` and
``cartpole_envs`` know no algorithm (the experiments that use both live in ``dvmpc_experiments``)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import cartpole_envs
import sb3_dvmpc
import ugv_envs

SOURCES = sorted(Path(sb3_dvmpc.__file__).parent.rglob("*.py"))
ENV_PACKAGES = ("ugv_envs", "cartpole_envs", "dvmpc_experiments")
ENV_SOURCES = sorted(p for pkg in (ugv_envs, cartpole_envs) for p in Path(pkg.__file__).parent.rglob("*.py"))
ALGORITHM_PACKAGES = ("sb3_dvmpc", "stable_baselines3", "dvmpc_experiments")


def _docstrings(tree: ast.AST) -> set[int]:
    """``id`` of every string that stands alone as a statement (module, class, function and attribute docstrings)."""
    return {
        id(node.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)
    }


def _names(tree: ast.AST) -> list[str]:
    """Every imported module, identifier, attribute and string constant that is not a docstring."""
    docs = _docstrings(tree)
    out: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            out += [node.module or "", *(a.name for a in node.names)]
        elif isinstance(node, ast.Name):
            out.append(node.id)
        elif isinstance(node, ast.Attribute):
            out.append(node.attr)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            out.append(node.value)
    return out


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.name)
def test_sb3_dvmpc_code_names_no_env_package(path: Path) -> None:
    named = [n for n in _names(ast.parse(path.read_text())) if any(pkg in n for pkg in ENV_PACKAGES)]
    assert not named, f"{path.name} names an env package outside docstrings and comments: {named}"


@pytest.mark.parametrize("path", ENV_SOURCES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_env_packages_code_names_no_algorithm(path: Path) -> None:
    named = [n for n in _names(ast.parse(path.read_text())) if any(pkg in n for pkg in ALGORITHM_PACKAGES)]
    assert not named, f"{path.name} names an algorithm package outside docstrings and comments: {named}"


def test_the_check_sees_a_name_in_code() -> None:
    tree = ast.parse('"""ugv_envs in a docstring is fine."""\nimport ugv_envs\nx = "ugv_envs:UGV/PathTracking-v0"\n')
    assert [n for n in _names(tree) if "ugv_envs" in n] == ["ugv_envs", "ugv_envs:UGV/PathTracking-v0"]
