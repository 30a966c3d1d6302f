"""A third-party plug-in package, built and installed into a temporary directory, is discovered through
its entry points: listed by `rvc-bt plugins`, validated by `rvc-bt validate`, and ticked in a real tree."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).parent / "plugin_pkg"


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    target = tmp_path_factory.mktemp("site")
    build = tmp_path_factory.mktemp("src") / "plugin_pkg"
    shutil.copytree(PKG, build, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    result = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                             "--no-index", "--target", str(target), str(build)],
                            capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    return target


def run(site: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=60, env=env,
                          check=False, cwd=PKG)


def test_plugins_lists_the_third_party_skill_and_condition(site: Path) -> None:
    result = run(site, "-m", "rvc_bt.cli", "plugins", "--json")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    skills = {s["name"]: s for s in data["skills"]}
    conditions = {c["name"]: c for c in data["conditions"]}
    assert "rvc-bt-demo-plugin" in skills["CountTicks"]["class"]
    (ticks,) = skills["CountTicks"]["params"]
    assert ticks == {"name": "ticks", "type": "int", "required": False, "unit": "", "default": 3,
                     "min": 1, "max": 100, "description": "ticks until SUCCESS"}
    assert conditions["TickBudget"]["params"][0]["name"] == "max_ticks"
    # the broken entry point is reported, and did not hide the others
    assert [(b["kind"], b["name"]) for b in data["broken"]] == [("condition", "Broken")]
    assert "ModuleNotFoundError" in data["broken"][0]["error"]
    text = run(site, "-m", "rvc_bt.cli", "plugins")
    assert "CountTicks" in text.stdout and "ticks: int, default 3 in [1, 100]" in text.stdout
    assert "failed to load (1):" in text.stdout


def test_validate_accepts_a_tree_using_the_plugin_and_names_typos(site: Path) -> None:
    ok = run(site, "-m", "rvc_bt.cli", "validate", "trees/count.yaml")
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert ok.stdout.strip() == "trees/count.yaml: ok"
    bad = run(site, "-m", "rvc_bt.cli", "validate", "trees/count.yaml", "trees/typo.yaml", "trees/broken.yaml")
    assert bad.returncode == 2
    assert "trees/typo.yaml:3:10: root.skill: unknown skill 'CountTiks'; did you mean 'CountTicks'?" in bad.stdout
    assert "trees/broken.yaml:4:23: root.while[0].condition: condition 'Broken' is installed" in bad.stdout
    assert "failed to load: ModuleNotFoundError" in bad.stdout
    over = run(site, "-m", "rvc_bt.cli", "validate", "trees/count.yaml", "--set", "counter.ticks=500")
    assert over.returncode == 2 and "500 is above the limit 100" in over.stdout
    field = run(site, "-m", "rvc_bt.cli", "validate", "trees/count.yaml", "--set", "budget.max_ticks=3")
    assert field.returncode == 2 and "node 'budget' has no field 'max_ticks'" in field.stdout


def test_a_tree_using_the_plugin_ticks_to_success(site: Path) -> None:
    result = run(site, "run_tree.py", "trees/count.yaml")
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.strip() == "status=SUCCESS ticks=4 counts={'counter': 4} stops=[]"


def test_the_guard_halts_the_plugin_skill_when_the_budget_runs_out(site: Path, tmp_path: Path) -> None:
    tree = tmp_path / "short.yaml"
    tree.write_text((PKG / "trees" / "count.yaml").read_text().replace("max_ticks: 10", "max_ticks: 2"))
    result = run(site, "run_tree.py", str(tree))
    assert result.returncode == 1
    assert result.stdout.strip() == "status=FAILURE ticks=3 counts={'counter': 2} stops=['counter: halted']"


def test_the_example_plugins_run_in_the_real_executive_on_the_simulator(site: Path, tmp_path: Path) -> None:
    """What docs/executive.md calls a complete package works with `rvc-bt run`, not only with a test context."""
    out = tmp_path / "run.json"
    env = {**os.environ, "PYTHONPATH": str(site)}
    result = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "--log-level", "warning", "run", "trees/count.yaml",
                             "--no-record", "--json", str(out)], capture_output=True, text=True, timeout=180,
                            env=env, check=False, cwd=PKG)
    summary = json.loads(out.read_text())
    assert summary["status"] == "success", result.stdout + result.stderr  # the tree succeeded (no puncture: exit 1)
    assert "needs" not in result.stderr
