"""precheck's cache of composed configs gives what Hydra's own composition gives.

Oracle: the same command line prechecked with the cache off
(``pipeline.precheck.composition_cache(False)``: one Hydra composition from the files for
every config, as before the cache), on good and bad command lines: the same cells (resolved
config, directory, overrides, study) or the same error (type, key, rule, the cell's
overrides), on a cold cache and a warm one; and the same composed config (every node,
``hydra`` included) from :class:`pipeline.precheck._Composer`. The cache must notice what a
composition reads: a config file edited, added or removed, a ConfigStore node stored, the
working directory and the environment.
"""
from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf

from pipeline import precheck as P
from pipeline import schema as S

from .reliability.test_bad_configs import LSLA, RIG, overrides
from .test_bad_config import CASES

TINY = ["scenario.duration=20", "scenario.window_s=10", "planner.l=1"]

GOOD = [
    [],
    ["planner=rig"],
    ["scenario=s4", "planner=rig", "planner.n_samples=9", "planner.r_near=4"],
    ["planner.l=2", "planner.m=5", "planner.branch=leaf", "estimator.kappa=1"],
    [*TINY, "scenario.V=0.05", "runs=4", "seed=3", "out=/tmp/x"],
    ["experiment=table2_3", "runs=7"],
    ["experiment=table2_3", "planner.l=2", "planner.m=3"],  # sets every swept key
    ["experiment=fig6", "hydra.mode=MULTIRUN"],
    ["-m", "experiment=table2_3", "planner.m=3"],
    ["--multirun", "experiment=table2_3", "planner.l=1", "planner.m=3,4", "seed=range(2)"],
    ["-m", "planner.l=range(1,3)", "planner.m=choice(3,5)"],
    ["-m", "planner=lsla,straight"],
    ["-m", "scenario=glob(s3*)", *TINY[:2]],
    ["+hydra.job.env_set.AOA_PRECHECK_T=1", *TINY],
    ["hydra.job.chdir=true", "scenario=s2"],
    ["~scenario.loss", "scenario=s3a"],
    ["scenario=s3a", "scenario.loss.0.time=100"],
    # a sweep over groups, a study (the optuna sweeper's edge cells), a shortened scenario
    *(["-m", f"experiment={name}"] for name in ("fig5", "rig_optuna", "ci_s4")),
]
# every other case of test_bad_config (one per kind of error; the list is ordered by kind)
BAD = [argv for argv, _, _ in CASES[::2]] + [
    ["experiment=table2_3"],  # declares a sweep: refused without -m by aoa-run
    ["experiment=table2_3", "planner.l=0"],
    ["experiment=fig6", "hydra.mode=MULTIRUN", "planner.l=0"],
    ["hydra.mode=MULTIRUN", "planner.l=0,1"],
    ["-m", "hydra.job.chdir=true,false"],
    ["-m", "planner=nope,lsla"],
    ["-m", "experiment=table2_3", "scenario.foo=1"],
    ["+hydra=1"],
    ["hydra.mode=sometimes"],
    ["-cn", "nope"],
    ["planner=rig", "planner.l=2"],
    ["scenario.beacons={kind:stationary}"],
]


def outcome(argv, whole_sweeps=False):
    """What precheck says of ``argv``: its cells, or its error, as plain data."""
    try:
        cells = P.precheck_cells(list(argv), whole_sweeps=whole_sweeps)
    except Exception as exc:  # noqa: BLE001 - the error is what is compared
        return ("error", type(exc).__name__, str(exc), getattr(exc, "key", None),
                getattr(exc, "rule", None), getattr(exc, "overrides", None))
    return ("cells", [(c.config, c.directory, c.overrides,
                       None if c.study is None else (c.study.name, c.study.n_trials))
                      for c in cells])


def uncached(argv, whole_sweeps=False):
    with P.composition_cache(False):
        return outcome(argv, whole_sweeps)


def declares_sweeps(argv) -> bool:
    """Whether aoa-run's ``whole_sweeps=True`` can change what precheck says of ``argv``: only
    without ``-m``, and only where the composed config may declare ``hydra.sweeper.params``
    (an experiment, or another primary config or config directory); elsewhere the two modes
    take the same path, cached or not, and one comparison checks it."""
    if {"-m", "--multirun"} & set(argv):
        return False
    return any(a.startswith(("experiment=", "+experiment=", "-cn", "--config-name", "-cd",
                             "--config-dir", "-cp", "--config-path")) for a in argv)


def test_both_modes_are_still_compared_where_they_differ():
    """The lines where whole_sweeps matters are compared in both modes, accepted and
    refused (an experiment's sweep without -m is refused only with whole_sweeps=True)."""
    from hydra.types import RunMode

    with P._Composer() as composer:  # the rule's premise: the primary config declares none
        assert not OmegaConf.select(composer.compose("config", [], RunMode.MULTIRUN),
                                    "hydra.sweeper.params")
    both = [(uncached(a, False), uncached(a, True)) for a in GOOD + BAD if declares_sweeps(a)]
    assert len(both) >= 5
    assert {whole[0] for _, whole in both} == {"cells", "error"}
    assert any(single != whole for single, whole in both)


@pytest.fixture
def cold():
    """An empty cache (restored afterwards, so that other tests keep theirs)."""
    saved = dict(P._COMPOSED)
    P._COMPOSED.clear()
    yield
    P._COMPOSED.clear()
    P._COMPOSED.update(saved)


@pytest.mark.parametrize("argv", GOOD + BAD, ids=[" ".join(a) or "(none)" for a in GOOD + BAD])
def test_cached_precheck_equals_uncached(argv, cold):
    modes = (False, True) if declares_sweeps(argv) else (False,)
    for whole_sweeps in modes:
        expected = uncached(argv, whole_sweeps)
        assert outcome(argv, whole_sweeps) == expected  # cold: composes and stores
        assert outcome(argv, whole_sweeps) == expected  # warm: from the cache


def test_good_and_bad_lines_both_compared():
    """The lists above hold accepted and refused command lines both (with the cache off)."""
    kinds = {uncached(a)[0] for a in GOOD[:6]} | {uncached(a)[0] for a in BAD[:3]}
    assert kinds == {"cells", "error"}


def test_cache_is_used(cold, monkeypatch):
    """The second precheck of the same group choice composes nothing anew, also after an
    environment variable the composition does not copy changed (pytest sets one per test)."""
    P.precheck([*TINY, "scenario.V=0.04"])
    entries = dict(P._COMPOSED)
    assert entries
    monkeypatch.setenv("AOA_PRECHECK_UNRELATED", "1")
    P.precheck([*TINY, "scenario.V=0.05", "seed=2"])
    assert dict(P._COMPOSED).keys() == entries.keys()
    assert all(P._COMPOSED[k] is v for k, v in entries.items())


def composition(overrides_, run_mode="RUN", **kw):
    """The composed config of one command line (its hydra node too), or its error."""
    from hydra.types import RunMode

    with P._Composer() as composer:
        try:
            cfg = composer.compose("config", list(overrides_), getattr(RunMode, run_mode), **kw)
        except Exception as exc:  # noqa: BLE001
            return ("error", type(exc).__name__, str(exc))
        return ("config", OmegaConf.to_container(cfg, resolve=False),
                OmegaConf.is_struct(cfg), OmegaConf.is_readonly(cfg.hydra))


COMPOSE_LINES = [[], ["planner=rig"], ["experiment=fig5", "scenario=s4"],
                 [*TINY, "scenario.V=2"], ["planner.l=1,2"], ["scenario.foo=1"],
                 ["planner=nope"], ["+scenario.foo=1", "hydra.job.chdir=true"]]


@pytest.mark.parametrize("run_mode", ["RUN", "MULTIRUN"])
@pytest.mark.parametrize("lines", COMPOSE_LINES, ids=[" ".join(c) or "(none)" for c in COMPOSE_LINES])
def test_cached_composition_equals_hydras(lines, run_mode, cold):
    with P.composition_cache(False):
        expected = composition(lines, run_mode)
    assert composition(lines, run_mode) == expected
    assert composition(lines, run_mode) == expected
    shared = composition(lines, run_mode, shared=True)
    assert shared == expected


def test_handed_out_copies_do_not_change_the_cache(cold):
    from hydra.types import RunMode

    with P._Composer() as composer:
        a = composer.compose("config", [], RunMode.RUN)
        a.scenario.V = 99.0
        b = composer.compose("config", [], RunMode.RUN)
    assert b.scenario.V != 99.0


@settings(deadline=None, max_examples=12, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(lines=st.one_of(overrides(LSLA, None), overrides(RIG, "rig")),
       multirun=st.booleans())
def test_drawn_command_lines_cached_equal_uncached(lines, multirun):
    argv = (["-m"] if multirun else []) + TINY + lines
    expected = uncached(argv)
    assert outcome(argv) == expected
    assert outcome(argv) == expected


# --- what the cache must notice --------------------------------------------------------

def test_an_edited_added_or_removed_config_file_is_seen(tmp_path, cold):
    (tmp_path / "scenario").mkdir()
    option = tmp_path / "scenario" / "mine.yaml"
    option.write_text("defaults:\n  - s1\n  - _self_\nV: 0.04\n")
    argv = ["--config-dir", str(tmp_path), "scenario=mine"]
    (cell,) = P.precheck(argv)
    assert cell["scenario"]["V"] == 0.04
    option.write_text("defaults:\n  - s1\n  - _self_\nV: 0.05\n")  # same size, new content
    os.utime(option, ns=(0, 10**9))  # even with an old time stamp
    (cell,) = P.precheck(argv)
    assert cell["scenario"]["V"] == 0.05
    (tmp_path / "scenario" / "other.yaml").write_text("defaults:\n  - s2\n")
    (cell,) = P.precheck(["--config-dir", str(tmp_path), "scenario=other"])
    assert cell["scenario"]["beacons"]["area"] == 10.0
    option.unlink()
    with pytest.raises(S.ConfigError) as info:
        P.precheck(argv)
    assert info.value.key == "scenario" and "unknown option 'mine'" in info.value.rule
    assert uncached(argv) == outcome(argv)


def test_a_new_configstore_node_is_seen(cold):
    from hydra.core.config_store import ConfigStore

    argv = ["scenario=stored_here"]
    before = outcome(argv)
    assert before[0] == "error"
    repo = ConfigStore.instance().repo
    ConfigStore.instance().store(group="scenario", name="stored_here",
                                 node={"defaults": ["s2", "_self_"], "V": 0.07})
    try:
        assert outcome(argv) == uncached(argv)
        (cell,) = P.precheck(argv)
        assert cell["scenario"]["V"] == 0.07
        ConfigStore.instance().store(group="scenario", name="stored_here",
                                     node={"defaults": ["s2", "_self_"], "V": 0.08})
        (cell,) = P.precheck(argv)
        assert cell["scenario"]["V"] == 0.08
    finally:
        del repo["scenario"]["stored_here.yaml"]
        if not repo["scenario"]:
            del repo["scenario"]
    assert outcome(argv) == before


def test_working_directory_and_environment_are_seen(tmp_path, monkeypatch, cold):
    from hydra.types import RunMode

    def hydra_runtime(lines):
        with P._Composer() as composer:
            cfg = composer.compose("config", lines, RunMode.RUN)
            return cfg.hydra.runtime.cwd, dict(cfg.hydra.job.env_set)

    lines = ["hydra.job.env_copy=[AOA_PRECHECK_T]"]
    monkeypatch.setenv("AOA_PRECHECK_T", "one")
    assert hydra_runtime(lines)[1] == {"AOA_PRECHECK_T": "one"}
    monkeypatch.setenv("AOA_PRECHECK_T", "two")
    assert hydra_runtime(lines)[1] == {"AOA_PRECHECK_T": "two"}
    here = hydra_runtime([])[0]
    monkeypatch.chdir(tmp_path)
    assert hydra_runtime([])[0] == str(tmp_path) != here


def test_cache_off_composes_every_time(cold):
    with P.composition_cache(False):
        P.precheck([])
    assert len(P._COMPOSED) == 0
