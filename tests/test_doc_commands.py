"""Every command of the user docs runs as shown.

The commands are the lines of the fenced ``sh`` blocks of README.md, docs/*.md and
examples/**/*.md (``console`` and ``text`` blocks show sessions and output, and are not
run; docs/TUTORIAL.md is run whole by tests/test_tutorial.py). Each command is checked the
cheapest way that still runs the real entry point on the command's own arguments:

- ``aoa-run ...``: with ``--dry-run`` added, through ``pipeline.app.main`` (the console
  script's function) in an empty directory: every cell composed and validated, nothing
  written; exit status 0;
- ``make T VAR=...``: ``make --dry-run`` on the repository's Makefile; exit status 0;
- ``aoa-analyze ...``, ``aoa-analyze compare ...``, ``aoa-view ...``,
  ``python -m analysis.leaderboard ...``: their argument parsers accept the arguments;
- any other ``python -m MODULE`` / ``python SCRIPT``: the module or script exists and its
  ``--help`` exits 0;
- README.md's own sequence (a first result, then "Using it") runs for real at a small size
  (4 runs of 20 s with a 10 s final window, the fewest runs a config accepts, on one pool
  worker, added to each ``aoa-run``; a sweep's cell directories, which Hydra names by
  their overrides, are renamed to the names the full-size command gives), so that every
  ``aoa-analyze``, ``aoa-view`` and ``compare`` there finds the directories the commands
  before it wrote.

Commands that need what a test cannot have (a Dask scheduler, Slurm, ``pip install``, a
plugin that is not installed, a background ``&`` job) are checked by their dry run only,
or skipped with the reason, and tests/test_plugin.py and tests/test_submitit_launcher.py run
those paths for real.
"""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
#: added to every aoa-run of README.md's sequence: a small size of the same cells (one pool
#: worker: a second would cost more to start than its half of 4 short runs)
SMALL = ["runs=4", "scenario.duration=20", "scenario.window_s=10", "runner.progress=log",
         "runner.workers=1"]
SKIP_PROGRAMS = {"pip", "dask", "rerun", "ls", "git", "cd", "mkdir", "export", "echo"}


def doc_files() -> list[Path]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
             *sorted((ROOT / "examples").rglob("*.md"))]
    return [f for f in files if f.name != "TUTORIAL.md"]


def commands(path: Path) -> list[tuple[int, str]]:
    """[(line number, command)] of the ``sh`` blocks, continuation lines joined."""
    out, text = [], path.read_text(encoding="utf-8")
    for m in re.finditer(r"^[ \t]*```sh\n(.*?)^[ \t]*```", text, re.S | re.M):
        first = text[:m.start()].count("\n") + 2
        lines, start, buf = m.group(1).splitlines(), None, ""
        for i, line in enumerate(lines):
            stripped = line.strip()
            if start is None:
                start = first + i
            if stripped.endswith("\\"):
                buf += stripped[:-1] + " "
                continue
            buf += stripped
            if buf.strip():
                out.append((start, buf.strip()))
            start, buf = None, ""
    return out


def split(command: str) -> tuple[dict, list[str]]:
    """(environment assignments, argv) of one command; ``; echo $?`` and comments dropped."""
    command = command.split(";")[0]
    words = shlex.split(command, comments=True)
    env = {}
    while words and re.fullmatch(r"[A-Z_][A-Z0-9_]*=.*", words[0]):
        k, v = words.pop(0).split("=", 1)
        env[k] = v
    if words:
        words[0] = Path(words[0]).name if words[0].startswith(".venv/bin/") else words[0]
    return env, words


ALL = [(p, n, c) for p in doc_files() for n, c in commands(p)]


def test_the_docs_have_commands():
    programs = {split(c)[1][0] for _, _, c in ALL if split(c)[1]}
    assert {"aoa-run", "aoa-analyze", "make", "python"} <= programs, programs
    assert len(ALL) > 40


def installed_planners() -> set[str]:
    from aoa_ipp.registry import planners

    return set(planners.names())


def installed_policies() -> set[str]:
    from aoa_ipp.policies import policies

    return set(policies.names())


def check(env: dict, argv: list[str], cwd: Path, monkeypatch) -> str | None:
    """Check one command (see the module's docstring); the reason when it is skipped."""
    prog, args = argv[0], argv[1:]
    if command_has_background(argv) or prog in SKIP_PROGRAMS:
        return f"{prog}: not runnable in a test"
    args = [a.replace("$SHARED", str(cwd / "shared")).replace("$R", str(cwd / "R")) for a in args]
    if prog == "aoa-run":
        planner = next((a.split("=", 1)[1] for a in args if a.startswith("planner=")), None)
        if planner and not set(planner.split(",")) <= installed_planners():
            return f"planner {planner} is a plugin that is not installed here"
        policy = next((a.split("=", 1)[1] for a in args if a.startswith("planner.policy=")), None)
        if policy and not set(policy.split(",")) <= installed_policies():
            return f"policy {policy} is a plugin that is not installed here (tests/test_rl_doc.py)"
        from pipeline import app

        monkeypatch.chdir(cwd)
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        assert app.main([*args, "--dry-run"]) == 0
    elif prog == "make":
        p = subprocess.run(["make", "--dry-run", "-C", str(ROOT), *args], capture_output=True,
                           text=True)
        assert p.returncode == 0, p.stderr
    elif prog == "aoa-analyze" and args[:1] == ["compare"]:
        from analysis import compare

        compare.build_parser().parse_args(args[1:])
    elif prog == "aoa-analyze":
        from analysis import cli

        cli.build_parser().parse_args(args)
    elif prog == "aoa-view":
        from analysis import rerun_view

        rerun_view.build_parser().parse_args(args)
    elif prog == "python" and args[:2] == ["-m", "analysis.leaderboard"]:
        from analysis import leaderboard

        leaderboard.build_parser().parse_args(args[2:])
    elif prog == "python":
        target = args[:2] if args[:1] == ["-m"] else args[:1]
        if target[0] != "-m":
            assert (ROOT / target[0]).is_file(), target
        p = subprocess.run([sys.executable, *target, "--help"], cwd=ROOT, capture_output=True,
                           text=True)
        assert p.returncode == 0, p.stderr[-2000:]
    else:
        raise AssertionError(f"a command of an unknown program: {prog}")
    return None


def command_has_background(argv: list[str]) -> bool:
    return "&" in argv


@pytest.mark.parametrize("path, line, command", ALL,
                         ids=[f"{p.relative_to(ROOT)}:{n}" for p, n, _ in ALL])
def test_command_runs_as_shown(path, line, command, tmp_path, monkeypatch):
    env, argv = split(command)
    reason = check(env, argv, tmp_path, monkeypatch)
    if reason:
        pytest.skip(reason)


def drop_small_from_cell_names(root: Path) -> None:
    """A sweep names its cells by their overrides, the test's small size included; rename
    them to the names the full-size command gives, which the README's next commands use."""
    small = {a for a in SMALL if not a.startswith(("runs=", "runner."))}
    for d in sorted(root.rglob("*"), key=lambda p: -len(p.parts)):
        parts = d.name.split(",")
        if d.is_dir() and small & set(parts) and not small >= set(parts):
            d.rename(d.with_name(",".join(p for p in parts if p not in small)))


def test_readme_sequence_runs_at_a_small_size(tmp_path):
    """README.md's first result and "Using it", in order, for real: 4 runs of 20 s."""
    run_env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ['PATH']}", RERUN_ANALYTICS="0")
    run_env.pop("DISPLAY", None)
    done = 0
    for line, command in commands(ROOT / "README.md"):
        env, argv = split(command)
        if argv[0] == "make":
            continue  # checked by its dry run above: `make sweep` is the full experiment
        if argv[0] == "aoa-run" and "--dry-run" not in argv:
            keys = {a.split("=", 1)[0] for a in SMALL}
            argv = [a for a in argv if a.split("=", 1)[0] not in keys] + SMALL
        p = subprocess.run([str(BIN / argv[0]), *argv[1:]], cwd=tmp_path, env=run_env,
                           capture_output=True, text=True)
        assert p.returncode == 0, f"README.md:{line}: {command}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}"
        done += 1
        if argv[0] == "aoa-run":
            drop_small_from_cell_names(tmp_path)
    assert done >= 7
    assert (tmp_path / "fig6.rrd").stat().st_size > 0
    assert (tmp_path / "results" / "first" / "metrics.json").is_file()
