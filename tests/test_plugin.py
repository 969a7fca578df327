"""A planner from another package, end to end: ``examples/plugin_planner`` is pip-installed
into a temporary directory (its own ``pyproject.toml`` declares the ``aoa_ipp.planners``
entry point), then run through the real ``aoa-run`` (validated like any planner, simulated by
spawned workers) and ``aoa-analyze``, and its MCAP files are read back.

The oracle for the flown turn rates is the plugin's rule itself, written out here: turn at
``fraction * omega_max`` to the left for ``period // 2`` steps, then to the right as long.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.log_format import run_file_name
from pipeline.log_reader import read_run

from ._plugin_site import install_plugin

ROOT = Path(__file__).resolve().parent.parent
PLUGIN = ROOT / "examples" / "plugin_planner"


def script(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory):
    target = tmp_path_factory.mktemp("site")
    env = install_plugin(PLUGIN, target)
    assert (target / "aoa_weave" / "__init__.py").is_file()
    return env


def run(cmd, env, cwd):
    return subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=300)


def test_plugin_planner_runs_through_aoa_run_and_aoa_analyze(plugin_env, tmp_path):
    out = tmp_path / "weave"
    res = run([script("aoa-run"), "planner=weave", "planner.period=10", "planner.fraction=0.5",
               "scenario.duration=30", "scenario.window_s=10", "runs=4", "runner.workers=2",
               "runner.batch_size=2", "runner.progress=none", f"out={out}"], plugin_env, tmp_path)
    assert res.returncode == 0, res.stderr
    record = json.loads((out / "cell.json").read_text())
    assert record["config"]["planner"] == {"name": "weave", "period": 10, "fraction": 0.5}
    omega_max = record["config"]["scenario"]["omega_max"]
    expected = np.where((np.arange(31) // 5) % 2 == 0, 1.0, -1.0) * 0.5 * omega_max
    for r in range(4):
        log = read_run(out / run_file_name(r))
        assert log.damage is None and log.run_index == r
        np.testing.assert_array_equal(log.arrays["omega"], expected)
        assert json.loads(log.metadata["config"])["planner"]["name"] == "weave"

    res = run([script("aoa-analyze"), str(out), "--no-figures", "--bootstrap", "50"],
              plugin_env, tmp_path)
    assert res.returncode == 0, res.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["planner"] == "weave" and metrics["period"] == 10
    assert metrics["runs_used"] == 4


def test_plugin_parameters_are_validated_like_any_planner(plugin_env, tmp_path):
    res = run([script("aoa-run"), "planner=weave", "planner.period=1", f"out={tmp_path / 'x'}"],
              plugin_env, tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip() == "aoa-run: error: planner.period: must be >= 2 (got 1)"
    assert not (tmp_path / "x").exists()
    res = run([script("aoa-run"), "planner=weave", "planner.speed=3", f"out={tmp_path / 'x'}"],
              plugin_env, tmp_path)
    assert res.returncode == 2 and "planner.speed" in res.stderr


def test_without_the_plugin_the_planner_is_unknown(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    res = run([script("aoa-run"), "planner=weave", f"out={tmp_path / 'x'}"], env, tmp_path)
    assert res.returncode == 2
    assert "planner: unknown option 'weave'" in res.stderr


def test_a_broken_plugin_is_named_and_the_others_still_work(tmp_path):
    """An entry point whose module fails to import is reported with its distribution."""
    site = tmp_path / "site"
    dist = site / "aoa_broken-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: aoa-broken\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[aoa_ipp.planners]\nbroken = aoa_broken_missing:SPEC\n")
    env = dict(os.environ, PYTHONPATH=str(site))
    res = run([script("aoa-run"), "planner=broken", f"out={tmp_path / 'x'}"], env, tmp_path)
    assert res.returncode == 2, res.stderr
    assert "aoa-broken" in res.stderr and "cannot be loaded" in res.stderr, res.stderr
    res = run([sys.executable, "-c", "from aoa_ipp.registry import planners; "
               "print(planners.names())"], env, tmp_path)
    assert res.returncode == 0 and "lsla" in res.stdout and "broken" not in res.stdout
