"""Lint and dead code, checked in `make test`: ruff (configured in pyproject.toml) and vulture (with
tests/vulture_whitelist.py for what it cannot see), over the project's roots only (``PY_ROOTS``: an
untracked scratch folder does not fail them). Each test fails with the findings shown.
"""

from __future__ import annotations

import functools
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PY_ROOTS = ("bench", "drivers", "reports", "tests", "benchmarks")
WHITELIST = "tests/vulture_whitelist.py"


def _tool(module: str, *args: str, root: Path = ROOT) -> subprocess.CompletedProcess:
    if importlib.util.find_spec(module) is None:
        pytest.fail(f"{module} is in the dev extras: pip install -e '.[dev]'")
    return subprocess.run([sys.executable, "-m", module, *args], cwd=root, capture_output=True, text=True, check=False)


def ruff_findings(root: Path = ROOT, *args: str) -> list[str]:
    """`ruff check` of ``args`` under ``root`` (its pyproject.toml), one line per finding."""
    out = _tool("ruff", "check", "--output-format", "concise", "--no-cache", *args, root=root)
    if out.returncode not in (0, 1):
        pytest.fail(f"ruff did not run: {out.stderr}")
    return [line for line in out.stdout.splitlines() if ":" in line and not line.startswith("Found ")]


def vulture_findings(root: Path = ROOT, paths: tuple[str, ...] = PY_ROOTS) -> list[str]:
    """vulture over ``paths`` with the whitelist, one line per finding (the tests count as users)."""
    whitelist = [WHITELIST] if (root / WHITELIST).exists() else []
    out = _tool("vulture", *[p for p in paths if (root / p).exists()], *whitelist, root=root)
    if out.returncode not in (0, 3):  # 3: dead code found
        pytest.fail(f"vulture did not run: {out.stderr}")
    return out.stdout.splitlines()


def _shown(findings: list[str]) -> str:
    return f"{len(findings)} finding(s):\n" + "\n".join(findings)


@functools.cache
def _tree_ruff() -> tuple[list[str], list[str]]:
    """The tree's ruff findings: (all but E501, E501)."""
    findings = ruff_findings(ROOT, *PY_ROOTS)
    return [f for f in findings if " E501 " not in f], [f for f in findings if " E501 " in f]


@functools.cache
def _tree_vulture() -> list[str]:
    return vulture_findings()


def test_ruff_finds_nothing():
    findings = _tree_ruff()[0]
    assert findings == [], _shown(findings)


def test_no_line_is_too_long():
    findings = _tree_ruff()[1]
    assert findings == [], _shown(findings)


def test_the_tree_is_formatted():
    out = _tool("ruff", "format", "--check", "--no-cache", *PY_ROOTS)
    assert out.returncode == 0, out.stdout + out.stderr


def test_vulture_finds_no_dead_code():
    findings = _tree_vulture()
    assert findings == [], _shown(findings) + f"\n(remove it, or say in {WHITELIST} who uses it)"


def test_the_checks_fail_on_planted_findings(tmp_path):
    """The same checks on a copy of the configuration with planted findings: each is reported."""
    (tmp_path / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text())
    (tmp_path / "bench").mkdir()
    (tmp_path / "bench" / "planted.py").write_text(
        "import os\n\n\n"
        "def used(values: list[int]) -> int:\n"
        "    total = 0\n"
        "    for a, b in zip(values, values[1:]):\n"
        "        total += a * b\n"
        "    return total\n\n\n"
        "def never_called() -> None:\n"
        "    pass\n\n\n"
        "print(used([1, 2]))\n"
    )
    codes = {line.split()[1] for line in ruff_findings(tmp_path, ".")}
    assert {"F401", "B905"} <= codes, codes  # the unused import, zip without strict=
    dead = vulture_findings(tmp_path, ("bench",))
    assert any("never_called" in line for line in dead), dead
    assert not any("'used'" in line for line in dead), dead
