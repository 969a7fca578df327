"""The per-step field declaration (aoa_ipp.trajectory.STEP_FIELDS) is the only place a log
field is written down: a declaration with extra fields goes through the real allocation,
writer, MCAP file, reader and analysis loader with nothing else changed.

Oracles: the arrays the files were written from, the plain ``mcap`` reader with the schema
embedded in each file (``mcap_protobuf.decoder.DecoderFactory``), and the golden files
written by the code before the declaration existed (tests/data).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from analysis.load import load_cell
from aoa_ipp.beacons import RandomWaypointBeacons
from aoa_ipp.model import ModelParams
from aoa_ipp.planners import make_planner
from aoa_ipp.simulate import Scenario, simulate
from aoa_ipp.trajectory import (BEACONS, RUN_ARRAYS, STEP_FIELDS, STEPS, StepField,
                                Trajectory, logged_arrays)
from aoa_ipp.ukf import UKFParams
from pipeline.log_format import field_table_markdown, step_class, step_proto_text
from pipeline.log_reader import read_run
from pipeline.log_writer import write_trajectory

DATA = Path(__file__).resolve().parent / "data"
MODEL, UKF = ModelParams(), UKFParams()
NEXT = max(f.number for f in STEP_FIELDS) + 1
#: Three new fields as a contributor would declare them: a float and an int per step (NaN
#: and 0 at k = 0, where nothing is measured) and a per-beacon float.
EXTRA = (
    StepField("extra_score", (STEPS,), "float64", "–", "a float per step", NEXT, "double"),
    StepField("extra_count", (STEPS,), "int64", "–", "an int per step", NEXT + 1, "int64"),
    StepField("extra_range", (STEPS, BEACONS), "float64", "km", "a float per beacon",
              NEXT + 2, "double"),
)
EXTENDED = STEP_FIELDS + EXTRA


def config_for(duration):
    return {"scenario": {"name": "s1", "duration": duration, "T": MODEL.T},
            "planner": {"name": "loiter"}, "estimator": {}, "runs": 2, "seed": 5}


@pytest.fixture(scope="module")
def extended_cell(tmp_path_factory):
    """A real simulate() batch copied into a Trajectory of the extended declaration, the
    extra fields filled as simulate.py would fill them, written as a cell."""
    sc = Scenario(MODEL, 12.0, [0.0, 0.0, np.pi], np.diag([2.25, 2.25, 0.0076]),
                  RandomWaypointBeacons(3, 20.0, 0.05), name="s1")
    base = simulate(sc, make_planner("loiter"), UKF, seed=5, runs=[0, 1])
    traj = Trajectory.allocate(base.run_index, base.t, n_beacons=3,
                               plan_points=base.plan.shape[2], fields=EXTENDED)
    # Allocation fills by dtype: what step 0 keeps when no measurement is taken there.
    assert np.isnan(traj.extra_score).all() and np.isnan(traj.extra_range).all()
    assert traj.extra_count.dtype == np.int64 and not traj.extra_count.any()
    for name in RUN_ARRAYS:
        getattr(traj, name)[:] = getattr(base, name)
    rng = np.random.default_rng(0)
    traj.extra_score[:, 1:] = rng.chisquare(3, (2, sc.n_steps))
    traj.extra_count[:, 1:] = traj.heard[:, 1:].sum(-1)
    traj.extra_range[:, 1:] = np.where(traj.heard[:, 1:], rng.uniform(0, 10, (2, sc.n_steps, 3)),
                                       np.nan)
    cell = tmp_path_factory.mktemp("cell")
    paths = write_trajectory(cell, traj, config=config_for(12.0), seed=5, model=MODEL, ukf=UKF)
    return cell, paths, traj


def assert_bitwise(got, want, names):
    for name in names:
        w = np.asarray(want[name])
        assert got[name].dtype == w.dtype and got[name].shape == w.shape, name
        assert got[name].tobytes() == w.tobytes(), name


def test_extra_fields_round_trip_through_real_files(extended_cell):
    _, paths, traj = extended_cell
    for i, path in enumerate(paths):
        log = read_run(path, EXTENDED)
        assert log.damage is None and log.n_steps == traj.n_steps
        assert list(log.arrays) == list(logged_arrays(EXTENDED))
        assert_bitwise(log.arrays, traj.run(i), logged_arrays(EXTENDED))


def test_plain_mcap_reader_sees_the_extra_fields(extended_cell):
    _, paths, traj = extended_cell
    with open(paths[1], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        steps = [m.decoded_message for m in reader.iter_decoded_messages(topics=["/aoa/step"])]
    assert len(steps) == traj.n_steps
    numbers = {f.name: f.number for f in type(steps[0]).DESCRIPTOR.fields}
    assert [numbers[f.name] for f in EXTRA] == [NEXT, NEXT + 1, NEXT + 2]
    np.testing.assert_array_equal([s.extra_score for s in steps], traj.extra_score[1])
    assert [s.extra_count for s in steps] == traj.extra_count[1].tolist()
    np.testing.assert_array_equal([list(s.extra_range) for s in steps], traj.extra_range[1])


def test_todays_reader_ignores_fields_it_does_not_declare(extended_cell):
    _, paths, traj = extended_cell
    log = read_run(paths[0])
    assert list(log.arrays) == list(logged_arrays(STEP_FIELDS))
    assert_bitwise(log.arrays, traj.run(0), logged_arrays(STEP_FIELDS))


def test_an_old_file_reads_without_the_new_fields():
    log = read_run(DATA / "golden_run_0003.mcap", EXTENDED)
    assert log.damage is None
    assert list(log.arrays) == ["t", "truth", "estimate", "covariance", "omega", "bearings",
                                "heard", "beacons", "objective", "decision_time_s", "plan"]


def test_analysis_loader_stacks_the_extra_fields(extended_cell):
    cell_dir, _, traj = extended_cell
    cell = load_cell(cell_dir, EXTENDED)
    assert cell.problems == [] and cell.run_index.tolist() == [0, 1]
    for name in RUN_ARRAYS + tuple(f.name for f in EXTRA):
        np.testing.assert_array_equal(cell.arrays[name], getattr(traj, name), err_msg=name)
    assert cell.arrays["extra_count"].dtype == np.int64
    assert "extra_score" not in load_cell(cell_dir).arrays


def test_message_text_and_table_follow_the_declaration():
    assert "  double extra_score = %d;" % NEXT in step_proto_text(EXTENDED)
    assert "  repeated double extra_range = %d;" % (NEXT + 2) in step_proto_text(EXTENDED)
    table = field_table_markdown(EXTENDED).splitlines()
    assert table[:-len(EXTRA)] == field_table_markdown().splitlines()
    assert table[-1] == (f"| `extra_range` | {NEXT + 2} | repeated double | B | (K+1, B) | km "
                         "| a float per beacon |")
    cls = step_class(EXTENDED)
    assert [f.name for f in cls.DESCRIPTOR.fields] == [f.name for f in EXTENDED]
    assert step_class(EXTENDED) is cls   # one class per declaration


def test_trajectory_checks_its_arrays_against_the_declaration():
    t = np.arange(4.0)
    traj = Trajectory.allocate([0, 1], t, n_beacons=2, plan_points=3)
    assert traj.plan.shape == (2, 4, 3, 2) and traj.heard.dtype == bool
    assert traj.failed_step.tolist() == [-1, -1] and traj.error == [None, None]
    arrays = dict(traj.arrays)
    with pytest.raises(TypeError, match="omega"):
        Trajectory([0, 1], t, **{k: v for k, v in arrays.items() if k != "omega"})
    arrays["beacons"] = arrays["beacons"][:, :, :1]
    with pytest.raises(ValueError, match=r"beacons has shape \(2, 4, 1, 2\), expected "
                                         r"\(2, 4, 2, 2\)"):
        Trajectory([0, 1], t, **arrays)


def test_declaration_rules():
    with pytest.raises(ValueError, match="cannot hold"):
        StepField("x", (STEPS,), "float64", "–", "", 99, "int64")
    with pytest.raises(ValueError, match="must start with"):
        StepField("x", (3,), "float64", "–", "", 99, "double")
    numbers = [f.number for f in STEP_FIELDS]
    assert numbers == sorted(set(numbers)) == list(range(1, len(STEP_FIELDS) + 1))
