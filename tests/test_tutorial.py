"""docs/TUTORIAL.md runs as written: every ```sh and ```python block, in order, in one empty
directory, with the project's console scripts on PATH (as the tutorial's set-up puts them).
A block that fails, or a python block whose own check fails, fails the test; the files the
tutorial says it writes must exist afterwards."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TUTORIAL = ROOT / "docs" / "TUTORIAL.md"


def blocks(text: str) -> list[tuple[str, str]]:
    """[(language, code)] of the fenced ``sh`` and ``python`` blocks, in order."""
    return [(lang, code) for lang, code in
            re.findall(r"^```(\w+)\n(.*?)^```", text, re.S | re.M) if lang in ("sh", "python")]


def test_blocks_are_found():
    langs = [lang for lang, _ in blocks(TUTORIAL.read_text(encoding="utf-8"))]
    assert langs.count("sh") >= 5 and langs.count("python") >= 2, langs


def test_tutorial_runs_as_written(tmp_path):
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
               RERUN_ANALYTICS="0", MPLBACKEND="Agg")
    env.pop("DISPLAY", None)
    for i, (lang, code) in enumerate(blocks(TUTORIAL.read_text(encoding="utf-8"))):
        cmd = ["bash", "-e", "-c", code] if lang == "sh" else [sys.executable, "-c", code]
        p = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True)
        assert p.returncode == 0, f"block {i} ({lang}) exited {p.returncode}:\n{code}\n" \
                                  f"--- stdout\n{p.stdout[-3000:]}\n--- stderr\n{p.stderr[-3000:]}"
        if lang == "python" and "from the steps" in code:
            assert p.stdout.count("from the steps") == 2, p.stdout  # both planners
    out = tmp_path / "results" / "tutorial"
    assert (out / "steps.parquet").is_file() and (out / "cells.parquet").is_file()
    assert (tmp_path / "lsla_run0.rrd").stat().st_size > 0
    assert (tmp_path / "position_error.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
