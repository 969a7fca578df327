"""Installing the ``tune`` extra next to SQLAlchemy 2 keeps SQLAlchemy 2.

pip resolves ``.[tune]`` (``--dry-run --report``: nothing is installed) for a throwaway
virtual environment that already holds SQLAlchemy 2; the plan must not replace it. The same
check on a requirement that does pin SQLAlchemy 1.x must flag the downgrade. Needs the
package index (skipped when SQLAlchemy 2 cannot be installed into the throwaway venv).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent


def pip(venv_python: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    # this interpreter's pip, acting on the throwaway environment (pip >= 22.3: --python)
    return subprocess.run([sys.executable, "-m", "pip", "--python", str(venv_python),
                           "--disable-pip-version-check", "--no-input", *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def planned(venv_python: Path, report: Path, *requirements: str) -> dict[str, Version]:
    """name -> version of what ``pip install REQUIREMENTS`` would install (or replace)."""
    res = pip(venv_python, "install", "--dry-run", "--quiet", "--report", str(report),
              *requirements)
    assert res.returncode == 0, res.stderr[-3000:]
    return {i["metadata"]["name"].lower(): Version(i["metadata"]["version"])
            for i in json.loads(report.read_text())["install"]}


def downgrades(plan: dict[str, Version], installed: dict[str, Version]) -> dict:
    return {name: (installed[name], v) for name, v in plan.items()
            if name in installed and v < installed[name]}


@pytest.fixture(scope="module")
def venv_with_sqlalchemy2(tmp_path_factory):
    """A throwaway venv (no pip of its own) holding SQLAlchemy 2 and what it needs."""
    root = tmp_path_factory.mktemp("tune_extra")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root / "venv")],
                   check=True, timeout=120)
    python = root / "venv" / "bin" / "python"
    res = pip(python, "install", "--quiet", "sqlalchemy>=2,<3")
    if res.returncode != 0:
        pytest.skip(f"cannot install SQLAlchemy 2 from the package index: {res.stderr[-300:]}")
    listed = pip(python, "list", "--format", "json")
    installed = {p["name"].lower(): Version(p["version"]) for p in json.loads(listed.stdout)}
    assert installed["sqlalchemy"].major == 2
    return python, installed, root


def test_tune_extra_keeps_sqlalchemy_2(venv_with_sqlalchemy2):
    python, installed, root = venv_with_sqlalchemy2
    plan = planned(python, root / "tune.json", f"{ROOT}[tune]")
    assert downgrades(plan, installed) == {}
    assert "sqlalchemy" not in plan  # the installed 2.x satisfies the extra
    assert plan["optuna"] >= Version("4")
    assert "hydra-optuna-sweeper" not in plan


def test_the_check_sees_a_downgrade(venv_with_sqlalchemy2):
    python, installed, root = venv_with_sqlalchemy2
    plan = planned(python, root / "pinned.json", "sqlalchemy>=1.4,<2")
    assert set(downgrades(plan, installed)) == {"sqlalchemy"}
