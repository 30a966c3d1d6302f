"""The executive sees only what a real system sees: nothing under rvc_bt/ imports `sim` or reads the truth key,
except evaluation code (bench, evaluation, and the command that launches the simulator itself)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "rvc_bt"
# Evaluation and offline data generation may read ground truth; the `sim` command launches the simulator;
# the recorder writes the truth topic to the file (for reports) and never hands it to the executive.
ALLOWED = ("rvc_bt/bench/", "rvc_bt/evaluation/", "rvc_bt/datasets/", "rvc_bt/recording/", "rvc_bt/report/",
           "rvc_bt/commands/sim.py")
# The key table itself names the truth key.
TRUTH_KEY_DEFINITION = ("rvc_bt/transport/keys.py",)


def _sources() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _sim_imports(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name == "sim" or a.name.startswith("sim.")]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "sim" or node.module.startswith("sim."):
                found.append((node.lineno, node.module))
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__"):
            for arg in node.args[:1]:
                if isinstance(arg, ast.Constant) and isinstance(arg.value, str) and arg.value.split(".")[0] == "sim":
                    found.append((node.lineno, arg.value))
    return found


def _truth_reads(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr == "sim_truth":
            found.append((node.lineno, ".sim_truth"))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and "sim/truth" in node.value:
            found.append((node.lineno, repr(node.value)))
    return found


def test_the_scan_sees_the_package() -> None:
    assert len(_sources()) > 10


@pytest.mark.parametrize("path", _sources(), ids=_rel)
def test_executive_never_imports_the_simulator(path: Path) -> None:
    rel = _rel(path)
    if rel.startswith(ALLOWED):
        return
    offenders = _sim_imports(ast.parse(path.read_text(), filename=rel))
    assert not offenders, f"{rel} imports the simulator: {offenders} (only {ALLOWED} may)"


@pytest.mark.parametrize("path", _sources(), ids=_rel)
def test_executive_never_reads_ground_truth(path: Path) -> None:
    rel = _rel(path)
    if rel.startswith(ALLOWED) or rel in TRUTH_KEY_DEFINITION:
        return
    offenders = _truth_reads(ast.parse(path.read_text(), filename=rel))
    assert not offenders, f"{rel} touches the simulator's truth key: {offenders} (only {ALLOWED} may)"


def _bench_imports(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        found += [(node.lineno, n) for n in names if n == "rvc_bt.bench" or n.startswith("rvc_bt.bench.")][:1]
    return found


# The bench's lockstep client (SimClient) waits for a truth record after every step: a command that drives
# a robot through it would never work against a real device. Only evaluation code (which may read truth) and
# the bench command may import the package.
BENCH_IMPORTERS = ("rvc_bt/bench/", "rvc_bt/evaluation/", "rvc_bt/commands/bench.py")


@pytest.mark.parametrize("path", _sources(), ids=_rel)
def test_only_the_bench_command_imports_the_bench_package(path: Path) -> None:
    rel = _rel(path)
    if rel.startswith(BENCH_IMPORTERS):
        return
    offenders = _bench_imports(ast.parse(path.read_text(), filename=rel))
    assert not offenders, f"{rel} imports the bench package: {offenders} (only {BENCH_IMPORTERS} may)"


def test_the_checks_catch_a_violation() -> None:
    bad = ast.parse("import sim.scene\nfrom sim import render\nx = keys.sim_truth\ny = 'rvc/sim/truth'\n")
    assert [m for _, m in _sim_imports(bad)] == ["sim.scene", "sim"]
    assert len(_truth_reads(bad)) == 2
    bench = ast.parse("from rvc_bt.bench.sim_bench import SimClient\nimport rvc_bt.bench.trials\n"
                      "from rvc_bt import bench\n")
    assert [m for _, m in _bench_imports(bench)] == ["rvc_bt.bench.sim_bench", "rvc_bt.bench.trials", "rvc_bt.bench"]
