"""The way in, through the real entry points: ``aoa-run --help`` and the reference of every
config key (docs/CONFIG.md), the suggestions for an unknown key, an experiment's sweep
without ``-m``, ``aoa-analyze --help``, ``aoa-view`` without a display, ``make help`` and the
replications variable, the licence, and the plugin example's README.

The oracles are the declarations themselves, read here field by field with
:mod:`dataclasses` (not through :func:`pipeline.schema.parameter_table`, which builds the
reference), the Makefile's own assignments, and the commands' documented output.
"""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from aoa_ipp.registry import beacon_models, estimators, planners
from aoa_ipp.schema import Params, field_info
from aoa_ipp.simulate import ScenarioParams
from pipeline.schema import JobParams, RunnerParams
from tests.test_plugin import plugin_env  # noqa: F401 - the installed example plugin

ROOT = Path(__file__).resolve().parent.parent
CONFIG_DOC = ROOT / "docs" / "CONFIG.md"
PLUGIN_README = ROOT / "examples" / "plugin_planner" / "README.md"
GOLDEN_RUN = ROOT / "tests" / "data" / "golden_run_0001.mcap"


def script(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def run(cmd, cwd, env=None, timeout=300):
    env = {k: v for k, v in (env or os.environ).items() if k != "HYDRA_FULL_ERROR"}
    return subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def aoa_run(*args, cwd, env=None):
    return run([script("aoa-run"), *args], cwd, env)


def declared_keys(cls, prefix: str) -> dict:
    """{key: dataclasses.Field} of a Params class, nested parameter sets as their fields."""
    out = {}
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}" if prefix else f.name
        out[key] = f
        if isinstance(f.default, Params) and key != "scenario.beacons":  # beacons: by kind
            out.update(declared_keys(type(f.default), key))
    return out


def config_doc_tables() -> dict:
    """{heading: {table row key: row}} of docs/CONFIG.md (sections and subsections)."""
    out, heading = {}, None
    for line in CONFIG_DOC.read_text().splitlines():
        if line.startswith("#"):
            heading = line.lstrip("#").strip().strip("`")
            out[heading] = {}
        m = re.match(r"\| `([^`]+)` \|", line)
        if m and heading is not None:
            out[heading][m.group(1)] = line
    return out


def help_blocks(text: str) -> dict:
    """{block title: {key: (head line, meaning line)}} of an ``aoa-run --help`` key listing."""
    blocks, title, lines = {}, None, text.splitlines()
    for i, line in enumerate(lines):
        if line and not line.startswith(" ") and line.endswith(":"):
            title = line[:-1]
            blocks[title] = {}
            continue
        m = re.match(r"  (\S+)(?: = |: )", line)
        if m and title is not None:
            meaning = lines[i + 1].strip() if i + 1 < len(lines) and lines[i + 1].startswith("      ") else ""
            blocks[title][m.group(1)] = (line, meaning)
    return blocks


# ---------------------------------------------------------------------------------------
# docs/CONFIG.md covers every declared key


def test_config_doc_has_every_declared_key_of_every_builtin_option():
    tables = config_doc_tables()
    expected = {"Job": declared_keys(JobParams, ""), "Runner": declared_keys(RunnerParams, "runner")}
    scenario = {k: f for k, f in declared_keys(ScenarioParams, "scenario").items()
                if k != "scenario.beacons"}
    scenario["scenario.loss[i].beacon"] = scenario["scenario.loss[i].time"] = None
    expected["Scenario"] = scenario
    for name, spec in beacon_models.items():
        expected[f"scenario.beacons.kind={name}"] = declared_keys(spec.params, "scenario.beacons")
    for group, registry in (("planner", planners), ("estimator", estimators)):
        for name, spec in registry.items():
            if not registry.origin(name):
                expected[f"{group}={name}"] = declared_keys(spec.params, group)
    for heading, keys in expected.items():
        documented = set(tables[heading])
        if heading == "Scenario":
            documented.discard("scenario.beacons.kind")
        assert documented == set(keys), (heading, documented ^ set(keys))
    for heading, keys in expected.items():
        for key, f in keys.items():
            if f is None:
                continue
            info = field_info(f)
            row = tables[heading][key]
            assert info.doc.replace("|", "\\|") in row, (key, row)
            for rule in info.rules:
                assert rule.text in row, (key, rule.text, row)
            if info.unit:
                assert f"| {info.unit} |" in row, (key, row)
    # every scenario option of conf/ is a column of the scenario options table
    text = CONFIG_DOC.read_text()
    options = sorted(p.stem for p in (ROOT / "conf" / "scenario").glob("*.yaml"))
    head = next(line for line in text.splitlines() if line.startswith("| key | `scenario="))
    assert re.findall(r"`scenario=(\w+)`", head) == options


def test_config_doc_scenario_options_are_what_aoa_run_composes():
    """The s4 column of the scenario options table: every value it lists is the value the
    real aoa-run --cfg job composes for scenario=s4 (an independent Hydra run)."""
    import json

    from omegaconf import OmegaConf

    text = CONFIG_DOC.read_text()
    lines = text.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("| key | `scenario="))
    options = re.findall(r"`scenario=(\w+)`", lines[head])
    column = options.index("s4")
    res = run([script("aoa-run"), "scenario=s4", "--cfg", "job"], ROOT)
    assert res.returncode == 0, res.stderr
    composed = OmegaConf.to_container(OmegaConf.create(res.stdout))["scenario"]
    checked = 0
    for line in lines[head + 2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        key, value = cells[0].strip("`"), cells[1 + column].strip("`")
        if not value:
            continue
        node = composed
        for part in key.split(".")[1:]:
            node = node[part]
        try:
            documented = json.loads(value)
        except ValueError:
            documented = value  # a string
        assert documented == node, (key, value, node)
        checked += 1
    assert checked >= 8  # name, duration, x0, q, sigma2, sigma2_min, kind, positions, window


# ---------------------------------------------------------------------------------------
# aoa-run --help


def test_aoa_run_help_lists_the_chosen_planner_and_aoa_runs_own_flags(tmp_path):
    res = aoa_run("planner=tree", "--help", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert os.listdir(tmp_path) == []  # nothing written
    out = res.stdout
    for flag in ("-m, --multirun", "--dry-run", "--recompute", "--cfg job", "--hydra-help"):
        assert re.search(rf"^  {re.escape(flag)}\s+\S", out, re.M), flag
    assert re.search(r"^  planner: .*\btree\*", out, re.M)
    blocks = help_blocks(out)
    tree = next(v for k, v in blocks.items() if k.startswith("planner=tree"))
    fields = declared_keys(planners.get("tree").params, "planner")
    assert set(tree) == set(fields)
    for key, f in fields.items():
        head, meaning = tree[key]
        info = field_info(f)
        assert meaning == info.doc, key
        for rule in info.rules:
            assert rule.text in head, (key, rule.text)
        if info.unit:
            assert f"; {info.unit}" in head, key
        if not isinstance(f.default, Params):
            assert head.startswith(f"  {key} = "), head
    assert "  planner.l = " not in out  # LSLA's keys are not this command line's
    # the same keys as the planner's table of docs/CONFIG.md
    assert set(tree) == set(config_doc_tables()["planner=tree"])
    # the job, the scenario, its beacon kind, the estimator and the runner are listed too
    assert set(blocks["job"]) == set(declared_keys(JobParams, ""))
    assert set(blocks["runner"]) == set(declared_keys(RunnerParams, "runner"))
    assert "scenario.beacons (kind=random_waypoint)" in blocks
    assert any(k.startswith("estimator=ukf") for k in blocks)


def test_aoa_run_help_shows_the_values_the_command_line_composes(tmp_path):
    res = aoa_run("scenario=s4", "planner=rig", "planner.r_near=4", "runs=7", "--help",
                  cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    blocks = help_blocks(res.stdout)
    assert blocks["job"]["runs"][0].startswith("  runs = 7 ")
    scenario = next(v for k, v in blocks.items() if k == "scenario (scenario=s4)")
    assert scenario["scenario.duration"][0].startswith("  scenario.duration = 2000.0 ")
    beacons = blocks["scenario.beacons (kind=stationary)"]
    assert list(beacons) == ["scenario.beacons.positions"]
    assert beacons["scenario.beacons.positions"][0].startswith(
        "  scenario.beacons.positions = [[2.2, -3.084], [1.374, 3.006], [-4.75, 4.552]] ")
    rig = next(v for k, v in blocks.items() if k.startswith("planner=rig"))
    assert rig["planner.r_near"][0].startswith("  planner.r_near = 4.0 ")
    assert os.listdir(tmp_path) == []


def test_aoa_run_help_of_a_sweep_lists_every_cells_planner(tmp_path):
    res = aoa_run("-m", "experiment=fig6", "--help", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    titles = [t for t in help_blocks(res.stdout) if t.startswith("planner=")]
    assert [t.split()[0] for t in titles] == ["planner=lsla", "planner=rig"]
    assert "first of its 2 cells" in res.stdout
    assert re.search(r"^  experiment: .*\bfig6\*", res.stdout, re.M)


def test_aoa_run_help_of_a_bad_command_line_is_the_one_line_error(tmp_path):
    res = aoa_run("planner=nope", "--help", cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "aoa-run: error: planner: unknown option 'nope' (choose from "
        + ", ".join(planners.names()) + ")"]
    assert res.stdout == "" and os.listdir(tmp_path) == []


# ---------------------------------------------------------------------------------------
# an unknown key names the nearest valid keys


@pytest.mark.parametrize("args, line, fixed", [
    (["planner.ll=3"], "planner.ll: unknown key; did you mean planner.l?", ["planner.l=3"]),
    (["planner=rig", "planner.r_nea=3"],
     "planner.r_nea: unknown key; did you mean planner.r_near?", ["planner=rig", "planner.r_near=3"]),
    (["runner.worker=2"], "runner.worker: unknown key; did you mean runner.workers?",
     ["runner.workers=2"]),
    (["scenario.beacons.cont=3"],
     "scenario.beacons.cont: unknown key; did you mean scenario.beacons.count?",
     ["scenario.beacons.count=3"]),
    (["estimator=pf", "estimator.particle=10"],
     "estimator.particle: unknown key; did you mean estimator.particles?",
     ["estimator=pf", "estimator.particles=10"]),
    (["planer.l=3"], "planer: unknown key; did you mean planner?", ["planner.l=3"]),
    # a key of another planner is no suggestion: rig has no l, and nothing near it
    (["planner=rig", "planner.l=3"], "planner.l: unknown key", None),
    (["planner.zzzz=1"], "planner.zzzz: unknown key", None),
])
def test_an_unknown_key_names_the_nearest_valid_keys(tmp_path, monkeypatch, capsys, args,
                                                    line, fixed):
    """aoa-run's main in this process (the console script's function)."""
    from pipeline.app import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    out = tmp_path / "never"
    assert main([*args, "runs=4", f"out={out}"]) == 2
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines() == [f"aoa-run: error: {line}"]
    assert captured.out == "" and os.listdir(tmp_path) == []
    if fixed is not None:  # the suggested key is valid: the command with it passes
        assert main([*fixed, "runs=4", f"out={out}", "--dry-run"]) == 0, capsys.readouterr().err
        assert os.listdir(tmp_path) == []


def test_the_unknown_key_of_the_console_script_keeps_its_one_line_error(tmp_path):
    out = tmp_path / "never"
    res = aoa_run("planner.ll=3", "runs=4", f"out={out}", cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "aoa-run: error: planner.ll: unknown key; did you mean planner.l?"]
    assert not out.exists() and os.listdir(tmp_path) == []


# ---------------------------------------------------------------------------------------
# an experiment that declares a sweep


def test_an_experiments_sweep_without_m_is_refused_with_the_fix(tmp_path):
    res = aoa_run("experiment=fig6", "runs=4", cwd=tmp_path)
    assert res.returncode == 2
    (line,) = res.stderr.strip().splitlines()
    assert line == ("aoa-run: error: experiment: experiment=fig6 declares a sweep "
                    "(planner=lsla,rig): add -m (--multirun) to run all of its cells, or set "
                    "those keys to one value")
    assert os.listdir(tmp_path) == []
    # with -m it runs whole: both cells (a dry run names them)
    res = aoa_run("-m", "experiment=fig6", "runs=4", "--dry-run", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    cells = [l.split(":")[0] for l in res.stdout.splitlines() if ": config " in l]
    assert cells == ["results/fig6/planner=lsla", "results/fig6/planner=rig"]
    # a command line that sets the swept key is one cell, as asked
    res = aoa_run("experiment=fig6", "planner=rig", "runs=4", "--dry-run", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert [l.split(":")[0] for l in res.stdout.splitlines() if ": config " in l] == ["results/fig6"]
    assert os.listdir(tmp_path) == []


# ---------------------------------------------------------------------------------------
# aoa-analyze --help


def test_aoa_analyze_help_lists_its_subcommands(tmp_path):
    from analysis import compare

    res = run([script("aoa-analyze"), "--help"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "aoa-analyze compare A B [options]" in res.stdout  # usage
    first = " ".join(compare.__doc__.split("\n\n")[0].split()).split(": ", 1)[1].rstrip(".")
    assert f"  aoa-analyze compare A B: {first};" in res.stdout
    sub = run([script("aoa-analyze"), "compare", "--help"], tmp_path)
    assert sub.returncode == 0 and sub.stdout.startswith("usage: aoa-analyze compare")


# ---------------------------------------------------------------------------------------
# aoa-view without a display


def test_aoa_view_without_a_display_fails_and_suggests_save(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    res = run([script("aoa-view"), GOLDEN_RUN], tmp_path, env=env)
    assert res.returncode == 2
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("aoa-view: no display") and "--save FILE.rrd" in line
    assert os.listdir(tmp_path) == []
    # the file itself is viewable: --save writes its recording in the same environment
    res = run([script("aoa-view"), GOLDEN_RUN, "--save", tmp_path / "run.rrd"], tmp_path, env=env)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "run.rrd").stat().st_size > 0


# ---------------------------------------------------------------------------------------
# make help, REPLICATIONS


needs_make = pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")


def makefile_variables() -> dict:
    """{NAME: (its default as written, its meaning)} of the Makefile's documented
    variables (a ``#: NAME meaning`` line, then ``NAME ?= default``)."""
    lines = (ROOT / "Makefile").read_text().splitlines()
    out = {}
    for i, line in enumerate(lines):
        m = re.match(r"#: ([A-Z_]+) (.*)", line)
        if m:
            assign = next(l for l in lines[i + 1:] if re.match(rf"{m.group(1)}\s*\?=", l))
            out[m.group(1)] = (assign.split("?=", 1)[1].strip(), m.group(2))
    return out


@needs_make
def test_make_help_shows_every_variables_default_and_expands_them():
    res = run(["make", "-s", "help"], ROOT)
    assert res.returncode == 0, res.stderr
    assert "$(" not in res.stdout
    variables = makefile_variables()
    assert {"RUNS", "REPLICATIONS", "OUT"} <= set(variables)
    lines = res.stdout.splitlines()
    for name, (default, meaning) in variables.items():
        if name == "REPLICATIONS":
            default = "1"  # ?= $(REPS), whose default is 1
        if "$(" in default:  # MACHINE: what nproc says
            assert any(l.startswith(f"  {name}=") and l.endswith(f" {meaning}") for l in lines)
        else:
            assert f"  {f'{name}={default}':<30} {meaning}" in lines, name
    assert "make analyze      analyze the sweep in results/table2_3 again" in res.stdout
    res = run(["make", "-s", "help", "OUT=/tmp/elsewhere", "REPLICATIONS=4"], ROOT)
    assert "analyze the sweep in /tmp/elsewhere/table2_3_x4 again" in res.stdout
    assert re.search(r"^  REPLICATIONS=4 ", res.stdout, re.M)


@needs_make
@pytest.mark.parametrize("variable", ["REPLICATIONS", "REPS"])
def test_make_sweep_replications_is_a_sweep_over_that_many_seeds(tmp_path, variable):
    res = run(["make", "-n", "sweep", f"{variable}=3", "RUNS=5"], ROOT)
    assert res.returncode == 0, res.stderr
    (line,) = [l for l in res.stdout.splitlines() if "/aoa-run " in l]
    seeds = "seed=" + ",".join(str(s) for s in range(3))
    assert line.endswith(f"aoa-run -m experiment=table2_3 runs=5 out=results/table2_3_x3 {seeds}")
    if variable == "REPLICATIONS":
        # the command itself: 3 seeds x 20 cells, checked by aoa-run without running anything
        args = line.split("aoa-run ", 1)[1].replace("out=results/", f"out={tmp_path}/").split()
        dry = aoa_run(*args, "--dry-run", cwd=tmp_path)
        assert dry.returncode == 0, dry.stderr
        assert dry.stdout.strip().splitlines()[-1].startswith(
            "aoa-run: dry run: 60 cells, 0 runs kept, 300 to compute")
    plain = run(["make", "-n", "sweep", "RUNS=5"], ROOT)
    (line,) = [l for l in plain.stdout.splitlines() if "/aoa-run " in l]
    assert line.rstrip().endswith("runs=5 out=results/table2_3") and "seed=" not in line


# ---------------------------------------------------------------------------------------
# LICENSE


def test_the_license_is_the_mit_license_pyproject_declares():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert "Copyright (c) 2026 the aoa-ipp authors" in text
    assert 'THE SOFTWARE IS PROVIDED "AS IS"' in text
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT"


# ---------------------------------------------------------------------------------------
# the plugin example: its README's commands, its keys in --help and the reference


def test_plugin_readme_commands_run_as_shown(plugin_env, tmp_path):  # noqa: F811
    text = PLUGIN_README.read_text()
    block = re.search(r"```sh\n(.*?)```", text, re.S).group(1)
    commands = [l.split() for l in block.splitlines() if "/aoa-run " in l]
    assert commands
    for cmd in commands:
        res = aoa_run(*cmd[1:], "--dry-run", cwd=tmp_path, env=plugin_env)
        assert res.returncode == 0, (cmd, res.stderr)
    # the error example, run as written: its documented line, exit 2, nothing written
    example = re.search(r"`(aoa-run planner=weave [^`]*)` stops with\s+`([^`]*)`", text)
    assert example, "the README's error example"
    cmd, message = example.group(1).split(), example.group(2)
    res = aoa_run(*cmd[1:], cwd=tmp_path, env=plugin_env)
    assert res.returncode == 2
    assert res.stderr.strip() == message
    assert os.listdir(tmp_path) == []


def test_plugin_keys_in_help_and_in_the_reference_of_its_environment(plugin_env, tmp_path):  # noqa: F811
    res = aoa_run("planner=weave", "--help", cwd=tmp_path, env=plugin_env)
    assert res.returncode == 0, res.stderr
    weave = next(v for k, v in help_blocks(res.stdout).items() if k.startswith("planner=weave"))
    assert set(weave) == {"planner.period", "planner.fraction"}
    assert weave["planner.period"] == ("  planner.period = 60   (int; steps; >= 2)",
                                       "steps of one full weave (a left and a right half)")
    assert "plugin: entry point weave = aoa_weave:SPEC" in res.stdout
    res = run([sys.executable, "-m", "pipeline.reference", "--markdown"], ROOT, env=plugin_env)
    assert res.returncode == 0, res.stderr
    assert "### `planner=weave`" in res.stdout
    assert "| `planner.period` | int | `60` | steps | >= 2 |" in res.stdout
    # the repository's copy lists the built-in entries only, whatever is installed
    doc = tmp_path / "CONFIG.md"
    res = run([sys.executable, "-m", "pipeline.reference", "--update-doc", doc], ROOT,
              env=plugin_env)
    assert res.returncode == 0, res.stderr
    assert doc.read_text() == CONFIG_DOC.read_text()
