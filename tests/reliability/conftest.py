"""Reliability suite: per-class case counts in the terminal summary, shared fixtures.

Each test module sets ``FAULT_CLASS``; a test counts its cases with the ``cases`` fixture
(``with cases("truncated at 1234"): ...``): a case is *tried* when entered and *survived*
when its assertions pass. :func:`pytest_terminal_summary` prints one line per class
(with or without ``-s``), which is what docs/RELIABILITY.md's table is filled from.
"""
from __future__ import annotations

import contextlib
import time
from collections import defaultdict

import pytest

from ._util import CELL_NAMES, SWEEP, aoa_run, analyze, metrics

CLASSES = ("killed sweeps", "damaged logs", "bad configs", "numerical stress",
           "failed workers", "exposure")
_CASES: dict = defaultdict(lambda: {"tried": 0, "survived": 0, "failed": []})
_TESTS: dict = defaultdict(lambda: {"passed": 0, "failed": 0, "skipped": 0, "xfailed": 0,
                                    "seconds": 0.0})
_T0: list = []


class CaseCounter:
    def __init__(self, cls: str):
        self.cls = cls

    @contextlib.contextmanager
    def __call__(self, name: str):
        entry = _CASES[self.cls]
        entry["tried"] += 1
        try:
            yield
        except BaseException as exc:
            known = type(exc).__name__ == "XFailed"
            entry["failed"].append(("known defect: " if known else "") + name)
            raise
        entry["survived"] += 1


def _class_of(item) -> str | None:
    return getattr(getattr(item, "module", None), "FAULT_CLASS", None)


@pytest.fixture
def cases(request) -> CaseCounter:
    cls = _class_of(request.node)
    assert cls in CLASSES, f"{request.node.module.__name__} sets no FAULT_CLASS"
    return CaseCounter(cls)


def pytest_collection_modifyitems(config, items):
    # The soak variants run only when asked for by marker (`pytest -m soak tests/reliability`),
    # so that a plain `pytest tests/` keeps its duration.
    if "soak" not in (config.getoption("markexpr", "") or ""):
        soak = [item for item in items if item.get_closest_marker("soak") is not None]
        if soak:
            config.hook.pytest_deselected(items=soak)
            items[:] = [item for item in items if item.get_closest_marker("soak") is None]
    for item in items:
        cls = _class_of(item)
        if cls is not None:
            item.user_properties.append(("fault_class", cls))


def pytest_sessionstart(session):
    _T0.append(time.monotonic())


def pytest_runtest_logreport(report):
    cls = dict(report.user_properties).get("fault_class")
    if cls is None:
        return
    entry = _TESTS[cls]
    entry["seconds"] += report.duration
    if report.when == "call" or (report.when == "setup" and not report.passed):
        if hasattr(report, "wasxfail"):
            entry["xfailed" if report.skipped else "failed"] += 1  # strict XPASS fails
        elif report.passed:
            entry["passed"] += 1
        elif report.skipped:
            entry["skipped"] += 1
        else:
            entry["failed"] += 1


def pytest_terminal_summary(terminalreporter):
    if not _TESTS:
        return
    tr = terminalreporter
    tr.section("reliability suite: cases per fault class")
    total = 0.0
    for cls in CLASSES:
        if cls not in _TESTS:
            continue
        c, t = _CASES[cls], _TESTS[cls]
        total += t["seconds"]
        line = (f"reliability: {cls}: {c['tried']} cases tried, {c['survived']} survived; "
                f"{t['passed']} tests passed, {t['failed']} failed, {t['xfailed']} xfailed, "
                f"{t['skipped']} skipped "
                f"({t['seconds']:.1f} s)")
        tr.write_line(line)
        for name in c["failed"][:5]:
            tr.write_line(f"reliability:   did not survive: {name}")
    tr.write_line(f"reliability: test time {total:.1f} s")


# ------------------------------------------------------------------------------ fixtures

@pytest.fixture(scope="session")
def reference_sweep(tmp_path_factory):
    """The suite's sweep (2 cells x 6 runs) run once without any fault, and analysed.

    Returns (sweep directory, {m: cell directory}, {m: metrics.json dict}).
    """
    root = tmp_path_factory.mktemp("reference")
    out = root / "sweep"
    res = aoa_run(*SWEEP, "runner.workers=2", "runner.batch_size=2", "runner.progress=none",
                  f"out={out}", cwd=root)
    assert res.returncode == 0, res.stderr
    code, _, err = analyze(out)
    assert code == 0, err
    cells = {m: out / name for m, name in CELL_NAMES.items()}
    return out, cells, {m: metrics(c) for m, c in cells.items()}


@pytest.fixture(scope="session")
def shared_session():
    """One local pool (2 spawned workers, no fault injected) for in-process run_cell calls."""
    from pipeline.runner import Session

    with Session() as s:
        yield s
