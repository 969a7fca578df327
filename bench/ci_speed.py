"""Wall time of the README's `make test` and of CI's `.ci/run` on a fresh clone, then of
`make test` again in that clone.

    python bench/ci_speed.py [--rev HEAD] [--out FILE.json]

The committed revision (``git clone`` of this checkout, then ``git checkout REV``; the
work tree's uncommitted changes are not in it) is measured in a temporary directory, the
way CI gets it: nothing installed, no compiled code cached. Three steps, one after the
other, each its own ``make`` with CI's environment (``RERUN_ANALYTICS=0``):

1. ``make test``: creates ``.venv`` from the registries, compiles the numba functions
   (the suite's warm-up) and runs the suite — what ``.ci/run`` runs first;
2. ``make check``: the CI sweep and its comparison with ``baselines/`` — what it runs next;
   ``.ci/run``'s time is the sum of the two;
3. ``make test`` again: the suite alone, with the environment and the compiled code in
   place, as a developer runs it a second time.

Each step records its wall time, pytest's own ``in N s`` where it prints one, its CPU
seconds and the 1-minute load average sampled every 30 s while it ran (the measurement
itself keeps about two cores busy, so a load well above 2 means something else was
running). The CPU seconds are user + system time of ``make`` and of every process it
waited for, and of theirs in turn (the OS's accounting of waited-for children): a process
whose parent was killed before it could wait for it is left out, so they are a lower
bound of the work, and that work over the cores a lower bound of the wall time. A step
that fails ends the measurement with its exit status and the tail of its output.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the steps, in order: (name, make target)
STEPS = (("make test, fresh clone", "test"), ("make check", "check"),
         ("make test, again", "test"))
#: pytest's closing line, ``N passed, M skipped in 505.45s (0:08:25)``
PYTEST_SUMMARY = re.compile(r"\b\d+ passed\b.* in ([0-9.]+)s\b")


def load_sampler(every_s: float = 30.0, last_sample: bool = True):
    """(samples, stop): ``samples`` fills with the 1-minute load average every ``every_s``
    until ``stop()`` is called, which also takes a last sample (unless not ``last_sample``).
    bench/bench.py's leaderboard section uses it too."""
    samples: list[float] = []
    done = threading.Event()

    def sample():
        while not done.wait(every_s):
            samples.append(os.getloadavg()[0])

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()

    def stop():
        done.set()
        thread.join()
        if last_sample:
            samples.append(os.getloadavg()[0])

    return samples, stop


def load_summary(samples: list[float]) -> dict | None:
    """min, median, max and count of load samples (None for none)."""
    if not samples:
        return None
    return {"min": min(samples), "median": statistics.median(samples), "max": max(samples),
            "samples": len(samples)}


def _step(name: str, target: str, clone: Path, env: dict) -> dict:
    print(f"ci_speed: {name}: make {target} in {clone}", flush=True)
    samples, stop = load_sampler()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(["make", "-C", str(clone), target], env=env, capture_output=True,
                          text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    stop()
    out = proc.stdout + proc.stderr
    pytest = PYTEST_SUMMARY.findall(proc.stdout)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    step = {"step": name, "command": f"make {target}", "wall_s": wall,
            "pytest_s": float(pytest[-1]) if pytest else None, "cpu_s": cpu,
            "exit_status": proc.returncode,
            "load_average": load_summary(samples)}
    if proc.returncode != 0:
        step["output_tail"] = out[-3000:]
    print(f"ci_speed: {name}: {wall / 60:.1f} min wall"
          + (f" (pytest {step['pytest_s']:.0f} s)" if step["pytest_s"] else "")
          + f", {cpu:.0f} CPU-s, exit {proc.returncode}, "
          f"load {step['load_average']['median']:.1f}", flush=True)
    return step


def measure(rev: str = "HEAD", keep: Path | None = None) -> dict:
    """The three steps on a fresh clone of ``rev`` (in ``keep`` if given, else a temporary
    directory removed afterwards)."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", rev], check=True,
                         capture_output=True, text=True).stdout.strip()
    top = keep or Path(tempfile.mkdtemp(prefix="aoa-ci-speed-"))
    clone = top / "aoa-ipp"
    try:
        subprocess.run(["git", "clone", "--quiet", str(ROOT), str(clone)], check=True)
        subprocess.run(["git", "-C", str(clone), "checkout", "--quiet", sha], check=True)
        # nothing of this checkout's environment: its venv, its path, its numba cache
        env = {k: v for k, v in os.environ.items()
               if k not in ("VIRTUAL_ENV", "PYTHONPATH", "NUMBA_CACHE_DIR")}
        env["RERUN_ANALYTICS"] = "0"
        env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                      if not p.startswith(str(ROOT)))
        steps = []
        for name, target in STEPS:
            steps.append(_step(name, target, clone, env))
            if steps[-1]["exit_status"] != 0:
                break
    finally:
        if keep is None:
            shutil.rmtree(top, ignore_errors=True)
    by = {s["step"]: s for s in steps}
    complete = all(s["exit_status"] == 0 for s in steps) and len(steps) == len(STEPS)
    result = {"rev": sha, "cpus": os.cpu_count(), "steps": steps, "complete": complete,
              "python_dont_write_bytecode": bool(os.environ.get("PYTHONDONTWRITEBYTECODE"))}
    if complete:
        result["ci_run_s"] = by["make test, fresh clone"]["wall_s"] + by["make check"]["wall_s"]
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rev", default="HEAD", help="the committed revision to clone (default HEAD)")
    ap.add_argument("--out", type=Path, default=None, help="write the result here as JSON")
    ap.add_argument("--keep", type=Path, default=None,
                    help="clone into this (new or empty) directory and keep it")
    args = ap.parse_args(argv)
    result = measure(args.rev, args.keep)
    text = json.dumps(result, indent=2)
    if args.out:
        args.out.write_text(text)
    else:
        print(text)
    return 0 if result["complete"] else 1


if __name__ == "__main__":
    sys.exit(main())
