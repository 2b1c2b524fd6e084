"""The source tree's architecture (docs/architecture.md): the layers and contracts of pyproject.toml's
[tool.importlinter] hold, no import cycle among modules (imports inside functions included), and an import
kept inside a function says why and goes down the layers."""

from __future__ import annotations

import ast
import importlib
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bench", "drivers", "reports")
STDLIB = set(sys.stdlib_module_names)
# No cycle is left (the last, diagnose.py and many.py, went when splitting a recording by DUT moved to
# bench.data.recording, where the recording is); a new cycle fails the test.
KNOWN_CYCLES: list[set[str]] = []


def _config(root: Path = ROOT) -> dict:
    return tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["importlinter"]


def _layers(root: Path = ROOT) -> list[str]:
    (contract,) = [c for c in _config(root)["contracts"] if c["type"] == "layers"]
    return contract["layers"]


def _modules(root: Path) -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


class _Imports(ast.NodeVisitor):
    """Every import of a module: (imported name, inside a function?, line), leaving out TYPE_CHECKING blocks."""

    def __init__(self, module: str, is_package: bool):
        self.package = module if is_package else module.rpartition(".")[0]
        self.depth = 0
        self.found: list[tuple[str, bool, int]] = []

    def visit_FunctionDef(self, node):
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_If(self, node):
        if "TYPE_CHECKING" in ast.unparse(node.test):  # allowed: never imported at run time
            for child in node.orelse:
                self.visit(child)
        else:
            self.generic_visit(node)

    def visit_Import(self, node):
        self.found += [(a.name, self.depth > 0, node.lineno) for a in node.names]

    def visit_ImportFrom(self, node):
        base = node.module or ""
        if node.level:
            parts = self.package.split(".")[: len(self.package.split(".")) - node.level + 1]
            base = ".".join(parts + ([base] if base else []))
        self.found += [(f"{base}.{a.name}", self.depth > 0, node.lineno) for a in node.names]
        self.found.append((base, self.depth > 0, node.lineno))


def _graph(root: Path) -> tuple[dict[str, Path], list[tuple[str, str, bool, int]]]:
    """The modules and each import between two of them: (importer, imported module, inside a function, line)."""
    modules = _modules(root)
    edges = set()
    for name, path in modules.items():
        visitor = _Imports(name, path.name == "__init__.py")
        visitor.visit(ast.parse(path.read_text(encoding="utf-8")))
        for target, in_function, line in visitor.found:
            parts = target.split(".")
            known = next(
                (".".join(parts[:i]) for i in range(len(parts), 0, -1) if ".".join(parts[:i]) in modules), None
            )
            if known and known != name:
                edges.add((name, known, in_function, line))
    return modules, sorted(edges)


def _cycles(root: Path) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    modules, edges = _graph(root)
    succ: dict[str, set[str]] = {m: set() for m in modules}
    for a, b, _, _ in edges:
        succ[a].add(b)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in succ[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for m in sorted(modules):
        if m not in index:
            visit(m)
    return out


def _layer_of(module: str, layers: list[str]) -> int | None:
    for i, layer in enumerate(layers):
        if module == layer or module.startswith(layer + "."):
            return i
    return None


def _unsaid_lazy_imports(root: Path) -> list[str]:
    """Imports inside functions that do not say why they are there (a ``# lazy:`` comment on the line or the
    line above, or a module's ``# Lazy imports`` note), and project imports inside functions that go up."""
    layers = _layers(root)
    modules, edges = _graph(root)
    problems = []
    for name, path in modules.items():
        lines = path.read_text(encoding="utf-8").splitlines()
        declared = any(line.startswith("# Lazy imports") for line in lines)
        visitor = _Imports(name, path.name == "__init__.py")
        visitor.visit(ast.parse("\n".join(lines)))
        for target, in_function, line in visitor.found:
            top = target.split(".")[0]
            if not in_function or top in STDLIB or not top:
                continue
            said = "lazy" in lines[line - 1].partition("#")[2].lower() or lines[line - 2].strip().startswith("# lazy")
            if not (said or declared):
                problems.append(
                    f"{path.relative_to(root)}:{line}: {target} imported inside a function without a reason"
                )
    for a, b, in_function, line in edges:
        la, lb = _layer_of(a, layers), _layer_of(b, layers)
        if in_function and la is not None and lb is not None and lb < la:
            problems.append(
                f"{modules[a].relative_to(root)}:{line}: {a} imports {b} (a higher layer) inside a function"
            )
    return sorted(set(problems))


def _lint(root: Path) -> subprocess.CompletedProcess:
    code = "import sys; from importlinter.cli import lint_imports; sys.exit(lint_imports(no_cache=True, no_logo=True))"
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=root,
        env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_the_import_contracts_hold():
    proc = _lint(ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert re.search(r"Contracts: (\d+) kept, 0 broken", proc.stdout)


def test_every_layer_and_contract_module_exists():
    modules = _modules(ROOT)
    named = set(_layers())
    for c in _config()["contracts"]:
        named |= set(c.get("source_modules", [])) | set(c.get("forbidden_modules", [])) | set(c.get("modules", []))
    assert sorted(named - set(modules)) == []
    top = {
        m for m in modules if m.count(".") == 1 and m.split(".")[0] == "bench" and (ROOT / m.replace(".", "/")).is_dir()
    }
    assert sorted(top - named) == []  # every package of bench/ is in a layer


def test_no_import_cycle_among_modules_even_inside_functions():
    assert sorted(map(sorted, _cycles(ROOT))) == sorted(map(sorted, KNOWN_CYCLES))


def test_an_import_inside_a_function_says_why_and_goes_down():
    assert _unsaid_lazy_imports(ROOT) == []


def _tree(tmp_path: Path) -> Path:
    root = tmp_path / "tree"
    for pkg in PACKAGES:
        shutil.copytree(
            ROOT / pkg, root / pkg, ignore=shutil.ignore_patterns("__pycache__", "out", "static", "templates")
        )
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    return root


def test_the_checks_catch_an_upward_or_cyclic_import_inside_a_function(tmp_path):
    root = _tree(tmp_path)
    names = root / "bench" / "core" / "names.py"
    names.write_text(
        names.read_text(encoding="utf-8") + "\n\ndef _engine():\n"
        "    from bench.control.engine.runner import Engine\n\n    return Engine\n",
        encoding="utf-8",
    )
    assert any("bench/core/names.py" in p and "higher layer" in p for p in _unsaid_lazy_imports(root))
    assert any("bench/core/names.py" in p and "without a reason" in p for p in _unsaid_lazy_imports(root))
    assert any("bench.core.names" in c for c in _cycles(root))  # the engine reads procedures, which use names


@pytest.mark.slow
def test_the_import_linter_catches_an_upward_import_inside_a_function(tmp_path):
    root = _tree(tmp_path)
    names = root / "bench" / "core" / "names.py"
    names.write_text(
        names.read_text(encoding="utf-8") + "\n\ndef _engine():\n"
        "    from bench.control.engine import runner  # lazy: planted by the test\n\n    return runner\n",
        encoding="utf-8",
    )
    proc = _lint(root)
    assert proc.returncode == 1, proc.stdout
    assert "bench.core.names -> bench.control.engine.runner" in proc.stdout and "BROKEN" in proc.stdout


def test_the_architecture_doc_names_packages_that_exist_and_every_layer_in_order():
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    modules = _modules(ROOT)
    named = set(re.findall(r"`((?:bench|drivers|reports)(?:\.\w+)*)`", text))

    def exists(name: str) -> bool:  # a module, or a name a module defines (`reports.render.write_report`)
        module, _, attr = name.rpartition(".")
        return name in modules or (module in modules and hasattr(importlib.import_module(module), attr))

    assert named and sorted(n for n in named if not exists(n)) == []
    picture = text.split("```")[1]  # the first code block: the layers, top first
    order = [layer for layer in _layers() if re.search(rf"(?<![\w.]){re.escape(layer)}(?![\w.])", picture)]
    assert order == _layers()
    positions = [re.search(rf"(?<![\w.]){re.escape(layer)}(?![\w.])", picture).start() for layer in order]
    assert positions == sorted(positions)


def test_parsing_the_command_line_loads_no_layer_above_the_inputs():
    """`bench --help` and every command's parser load the CLI, the inputs and what they need only: the engine,
    the instruments, the data layer and the analysis are imported by the command that runs them (start-up time)."""
    heavy = (
        "bench.control",
        "bench.data",
        "bench.sim",
        "bench.analysis",
        "bench.diagnosis",
        "bench.lot",
        "reports",
        "pyvisa",
        "pymodbus",
        "matplotlib",
        "scipy",
        "duckdb",
        "distributed",
    )
    probe = (
        "import sys, bench.cli\n"
        "bench.cli.build_parser()\n"
        f"heavy = {heavy!r}\n"
        "print('\\n'.join(sorted(m for m in sys.modules if any(m == h or m.startswith(h + '.') for h in heavy))))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split() == [], out.stdout
