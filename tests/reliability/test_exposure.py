"""Exposure: what the project listens on, and whether a config can make it run code.

- The Rerun viewer that ``aoa-view`` starts binds to 127.0.0.1: the command it runs
  (:func:`analysis.rerun_view.viewer_command`) passes ``--bind 127.0.0.1`` to a CLI whose
  default is 0.0.0.0 (read from the installed CLI's help), and ``aoa-view`` without
  ``--save`` runs exactly that command (the launch is intercepted; no viewer is started).
- Dask: the runner only connects a client to a user-supplied address; a client opens no
  listening socket (checked with psutil against a loopback LocalCluster of the test) and
  no project source starts a cluster, scheduler or server (AST scan).
- Hydra: no project source calls ``hydra.utils.instantiate``/``call`` (AST scan); a
  ``_target_`` key anywhere — in overrides, in a config directory's files, in the ``hydra``
  node (``hydra.callbacks`` would be instantiated by Hydra itself) — is refused before
  anything runs, also through the real ``aoa-run`` (nothing written, nothing called).
"""
from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline import precheck as P
from pipeline import schema as S

from ._util import TINY, aoa_run

FAULT_CLASS = "exposure"
ROOT = Path(__file__).resolve().parents[2]
SOURCES = sorted(p for d in ("pipeline", "analysis", "aoa_ipp", "bench") if (ROOT / d).is_dir()
                 for p in (ROOT / d).rglob("*.py"))
LOOPBACK = {"127.0.0.1", "::1"}


def code_strings_and_calls(path: Path):
    """(string constants outside docstrings, dotted names of called functions) of a file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    docstrings = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = getattr(node, "body", [])
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                docstrings.add(id(body[0].value))
    strings, calls, imports = [], [], []

    def dotted(n):
        if isinstance(n, ast.Name):
            return n.id
        if isinstance(n, ast.Attribute):
            inner = dotted(n.value)
            return f"{inner}.{n.attr}" if inner else n.attr
        return ""

    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            strings.append(node.value)
        elif isinstance(node, ast.Call):
            calls.append(dotted(node.func))
        elif isinstance(node, ast.ImportFrom):
            imports += [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            imports += [a.name for a in node.names]
    return strings, calls, imports


def test_sources_were_found():
    names = {p.relative_to(ROOT).as_posix() for p in SOURCES}
    assert {"pipeline/runner.py", "pipeline/execution.py", "pipeline/precheck.py",
            "analysis/rerun_view.py"} <= names


# ------------------------------------------------------------------------------ Rerun

def test_viewer_command_binds_loopback_only(cases):
    from analysis import rerun_view as rv

    with cases("viewer command binds 127.0.0.1"):
        cmd = rv.viewer_command(Path("/tmp/x.rrd"))
        assert cmd[:3] == [sys.executable, "-m", "rerun_cli"] and cmd[-1] == "/tmp/x.rrd"
        i = cmd.index("--bind")
        assert cmd[i + 1] == "127.0.0.1" and cmd.count("--bind") == 1
        assert not any(a in ("0.0.0.0", "::", "--serve", "--serve-web", "--web-viewer")
                       for a in cmd)
    with cases("the installed rerun CLI has --bind and defaults it to 0.0.0.0"):
        help_text = subprocess.run([sys.executable, "-m", "rerun_cli", "--help"],
                                   capture_output=True, text=True, timeout=60,
                                   env=dict(os.environ, RERUN_ANALYTICS="0")).stdout
        section = help_text[help_text.index("--bind"):][:400]
        assert "[default: 0.0.0.0]" in section  # so the explicit loopback bind is needed


def test_aoa_view_launches_exactly_that_command(tmp_path, monkeypatch, reference_sweep, cases):
    from analysis import rerun_view as rv

    _, cells, _ = reference_sweep
    launched = []

    def fake_call(cmd, env=None):  # the viewer itself is never started in tests
        launched.append((list(cmd), dict(env or {})))
        assert Path(cmd[-1]).is_file()  # the recording exists while the viewer would run
        return 0

    monkeypatch.setattr(rv.subprocess, "call", fake_call)
    monkeypatch.setenv("DISPLAY", ":0")  # a display for the (faked) viewer to open on
    with cases("aoa-view without --save: the launched command"):
        assert rv.main([str(cells[3]), "--max-runs", "2"]) == 0
        (cmd, env), = launched
        assert cmd == rv.viewer_command(Path(cmd[-1]))
        assert env.get("RERUN_ANALYTICS") == "0"
        assert not Path(cmd[-1]).exists()  # the temporary recording is cleaned up


def test_no_source_starts_a_rerun_server(cases):
    with cases("AST scan: no rr.spawn / serve_grpc / serve_web / 0.0.0.0 in the sources"):
        for path in SOURCES:
            strings, calls, _ = code_strings_and_calls(path)
            bad = [c for c in calls if re.search(r"(^|\.)(spawn|serve|serve_grpc|serve_web)$", c)
                   and ("rr" in c.split(".")[0] or "rerun" in c)]
            assert not bad, (path, bad)
            assert not [s for s in strings if "0.0.0.0" in s or s == "::"], path


# ------------------------------------------------------------------------------ Dask

def test_no_source_starts_a_dask_cluster(cases):
    with cases("AST scan: no LocalCluster / Scheduler / Worker / Nanny / dashboard"):
        for path in SOURCES:
            strings, calls, imports = code_strings_and_calls(path)
            names = calls + imports
            bad = [n for n in names if re.search(
                r"(^|\.)(LocalCluster|SpecCluster|Scheduler|Worker|Nanny|SSHCluster|"
                r"start_http_server|serve_forever|HTTPServer|bind)$", n)]
            assert not bad, (path, bad)
            assert not [s for s in strings if "dashboard" in s], path


def test_dask_runner_only_connects_and_listens_nowhere(cases):
    psutil = pytest.importorskip("psutil")
    distributed = pytest.importorskip("distributed")
    from pipeline.execution import ExecutorHandle, check_runner

    with cases("runner=dask without address is refused"):
        with pytest.raises(ValueError, match=r"^runner.address: required for runner=dask"):
            check_runner({"kind": "dask", "address": None})
        with pytest.raises(S.ConfigError, match=r"runner.address"):
            P.precheck([*TINY, "runner=dask", "runner.address=' '"])

    def listening():
        return {(c.laddr.ip, c.laddr.port) for c in psutil.Process().net_connections(kind="inet")
                if c.status == psutil.CONN_LISTEN}

    with cases("a Dask client of the runner opens no listening socket"):
        with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                      host="127.0.0.1", dashboard_address=None,
                                      silence_logs=50) as cluster:
            before = listening()
            assert before and {ip for ip, _ in before} <= LOOPBACK  # the test's own scheduler
            handle = ExecutorHandle({"kind": "dask", "address": cluster.scheduler_address})
            try:
                assert handle.client.scheduler.address == cluster.scheduler_address
                assert listening() == before
            finally:
                handle.close()


# ------------------------------------------------------------------------------ Hydra

def test_no_source_uses_hydra_instantiate(cases):
    with cases("AST scan: no hydra.utils.instantiate / call"):
        for path in SOURCES:
            _, calls, imports = code_strings_and_calls(path)
            assert not [i for i in imports if i.startswith("hydra.utils")
                        and i.rsplit(".", 1)[-1] in ("instantiate", "call", "get_class",
                                                     "get_method", "get_object")], path
            assert not [c for c in calls if c.endswith("instantiate") or c == "hydra.utils.call"], path


TARGET_OVERRIDES = [
    "+_target_=os.system",
    "+scenario._target_=os.system",
    "+scenario.beacons._target_=os.system",
    "+planner._target_=builtins.print",
    "+planner.extra={_target_:os.system}",
    "scenario.loss=[{beacon:0,time:1.0,_target_:os.system}]",
    "+estimator.inner.deeper._target_=os.system",
    "+hydra.callbacks.evil._target_=builtins.print",
    "+hydra.launcher.extra._target_=builtins.print",
    "+hydra.sweeper.extra={_target_:builtins.print}",
]


@pytest.mark.parametrize("line", TARGET_OVERRIDES)
def test_a_target_in_an_override_is_refused(line, cases):
    with cases(f"precheck {line}"):
        with pytest.raises(S.ConfigError) as info:
            P.precheck([*TINY, line])
        key = info.value.key
        assert key.endswith("_target_") or key == P._override_key(line), str(info.value)
        assert "_target_ is not allowed" in info.value.rule


CONFIG_DIR_FILES = {
    "an experiment file with a scenario _target_": (
        "experiment/evil.yaml",
        "# @package _global_\nscenario:\n  beacons:\n    _target_: os.system\n",
        ["experiment=evil"]),
    "a planner option that is a _target_": (
        "planner/evil.yaml", "defaults:\n  - lsla\n  - _self_\n"
        "_target_: os.system\n", ["planner=evil"]),
    "an experiment file with a hydra callback": (
        "experiment/cb.yaml",
        "# @package _global_\nhydra:\n  callbacks:\n    evil:\n      _target_: builtins.open\n"
        "      file: PWNED\n      mode: w\n", ["experiment=cb"]),
    "a logging config with a () factory": (
        "hydra/job_logging/evil.yaml",
        "version: 1\nhandlers:\n  h:\n    (): builtins.open\n    file: PWNED\n    mode: w\n",
        ["hydra/job_logging=evil"]),
}


@pytest.mark.parametrize("name", list(CONFIG_DIR_FILES))
def test_a_target_in_a_config_dir_is_refused(tmp_path, name, cases):
    rel, text, argv = CONFIG_DIR_FILES[name]
    extra = tmp_path / "conf"
    (extra / rel).parent.mkdir(parents=True)
    (extra / rel).write_text(text)
    with cases(f"--config-dir with {name}"):
        with pytest.raises(S.ConfigError) as info:
            P.precheck(["--config-dir", str(extra), *TINY, *argv])
        assert re.search(r"(_target_|\(\))$", info.value.key), str(info.value)


def test_aoa_run_refuses_code_in_configs_and_calls_nothing(tmp_path, cases):
    """The real console script: a hydra callback that would create a file, from a config dir
    and from an override. Exit 2, one line, no file anywhere."""
    extra = tmp_path / "conf"
    (extra / "experiment").mkdir(parents=True)
    pwned = tmp_path / "PWNED"
    (extra / "experiment" / "cb.yaml").write_text(
        "# @package _global_\nhydra:\n  callbacks:\n    evil:\n      _target_: builtins.open\n"
        f"      file: {pwned}\n      mode: w\n")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    for label, argv in (("config dir", ["--config-dir", str(extra), "experiment=cb"]),
                        ("override", [f"+hydra.callbacks.evil._target_=builtins.open",
                                      f"+hydra.callbacks.evil.file={pwned}",
                                      "+hydra.callbacks.evil.mode=w"])):
        with cases(f"aoa-run with a hydra callback _target_ in a {label}"):
            res = aoa_run(*argv, *TINY, "runs=4", f"out={tmp_path / 'never'}", cwd=cwd, timeout=120)
            assert res.returncode == 2, res.stderr
            line, = res.stderr.strip().splitlines()
            assert line.startswith("aoa-run: error: hydra.callbacks.evil._target_: "), line
            assert not pwned.exists() and os.listdir(cwd) == [] and not (tmp_path / "never").exists()
