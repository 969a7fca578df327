"""Policies as planners, end to end: ``examples/rl_policy`` is pip-installed into a temporary
directory (its ``pyproject.toml`` declares the ``aoa_ipp.policies`` entry point), run by the
real ``aoa-run`` with ``planner=policy``, and its MCAP files are read back.

The oracle: the same policy function driving the Gymnasium environment with the same seed
and runs gives the logged turn rates and estimates bit for bit.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.log_format import run_file_name
from pipeline.log_reader import read_run

from ._plugin_site import install_plugin

ROOT = Path(__file__).resolve().parent.parent
PLUGIN = ROOT / "examples" / "rl_policy"
SHORT = ["scenario.duration=40", "scenario.window_s=10"]


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory):
    target = tmp_path_factory.mktemp("site")
    env = install_plugin(PLUGIN, target)
    assert (target / "aoa_cem_policy" / "weights.npz").is_file()
    return target, env


def aoa_run(args, env, cwd):
    script = Path(sys.executable).with_name("aoa-run")
    return subprocess.run([str(script), *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def test_a_plugin_policy_flies_in_aoa_run_as_in_the_environment(plugin_site, tmp_path,
                                                                  monkeypatch):
    target, env = plugin_site
    out = tmp_path / "cell"
    res = aoa_run(["planner=policy", "planner.policy=cem_deepset", "scenario=s2", *SHORT,
                   "seed=2", "runs=4", "runner.workers=1", "runner.progress=none", f"out={out}"],
                  env, tmp_path)
    assert res.returncode == 0, res.stderr
    config = json.loads((out / "cell.json").read_text())["config"]
    assert config["planner"] == {"name": "policy", "policy": "cem_deepset",
                                 "proximity": "enforce", "m": 3}

    monkeypatch.syspath_prepend(str(target))
    from aoa_cem_policy import act, load_theta

    from aoa_ipp.envs import AOASelfLocalizationEnv

    theta = load_theta()
    environment = AOASelfLocalizationEnv(config=config)
    wmax = environment.core.model.omega_max
    for r in range(4):
        a = read_run(out / run_file_name(r)).arrays
        obs, info = environment.reset(seed=2, options={"run": r})
        done, k = False, 0
        while not done:
            obs, reward, done, _, info = environment.step(act(theta, obs[None], wmax))
            assert info["proximity"]["omega"] == a["omega"][k], (r, k)
            k += 1
            assert np.array_equal(info["estimate"], a["estimate"][k])
        assert k == 40


def test_an_unknown_policy_is_refused_in_one_line(plugin_site, tmp_path):
    _, env = plugin_site
    res = aoa_run(["planner=policy", "planner.policy=nope", f"out={tmp_path / 'x'}"], env,
                  tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip() == ("aoa-run: error: planner.policy: unknown policy 'nope' "
                                  "(choose from cem_deepset)")
    assert not (tmp_path / "x").exists()
