"""The compiled tree-level kernel computes the same UKF as aoa_ipp.ukf (the numpy reference)."""
import functools
import hashlib
from pathlib import Path

import numpy as np
import pytest

from aoa_ipp import ukf as U
from aoa_ipp.model import ModelParams, distances
from aoa_ipp.objectives import det3
from aoa_ipp.planners.lsla_kernel import HAVE_NUMBA, expand_level, kernel_constants

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")


def reference(mean, cov, omegas, beacons, heard, per_run, model, ukf):
    run = np.arange(mean.shape[0]) // per_run
    mp, pp, pts = U.predict(mean[:, None], cov[:, None], omegas, model, ukf, check=False)
    pu = U.covariance_update(mp, pp, heard[run][:, None], beacons[run][:, None], model, ukf,
                             points=pts, check=False)
    near = np.where(heard[run][:, None], distances(mp, beacons[run][:, None]), np.inf).min(-1)
    return mp, pp, pu, near


def kernel(mean, cov, omegas, beacons, heard, per_run, model, ukf, need_update=True, store_cov=True,
           exact=True):
    return expand_level(mean, cov, omegas, beacons, heard, per_run,
                        *kernel_constants(model, ukf, exact), need_update, store_cov)


def random_case(rng, runs, per_run, n_beacons):
    M = runs * per_run
    mean = np.column_stack([rng.uniform(-3, 3, (M, 2)), rng.uniform(-np.pi, np.pi, M)])
    mean[: M // 3, 2] = np.pi - rng.uniform(0, 1e-3, M // 3)  # headings at the seam
    mean[M // 3: 2 * M // 3, 2] = -np.pi + rng.uniform(0, 1e-3, M // 3)
    A = rng.standard_normal((M, 3, 3)) * rng.uniform(0.01, 0.3, (M, 1, 1))
    cov = A @ A.transpose(0, 2, 1) + 1e-5 * np.eye(3)
    beacons = rng.uniform(-6, 6, (runs, n_beacons, 2))
    heard = rng.random((runs, n_beacons)) > 0.25
    return mean, cov, beacons, heard


@pytest.mark.parametrize("redraw", [True, False])
@pytest.mark.parametrize("n_beacons", [1, 3, 4])
def test_kernel_equals_numpy_ukf(redraw, n_beacons):
    model, ukf = ModelParams(), U.UKFParams(redraw=redraw)
    rng = np.random.default_rng(n_beacons + 10 * redraw)
    for _ in range(5):
        mean, cov, beacons, heard = random_case(rng, 4, 6, n_beacons)
        omegas = np.linspace(-model.omega_max, model.omega_max, 5)
        got = kernel(mean, cov, omegas, beacons, heard, 6, model, ukf)
        want = reference(mean, cov, omegas, beacons, heard, 6, model, ukf)
        # predicted means: the kernel forms cos/sin(phi + T w / 2) by the addition formula
        np.testing.assert_allclose(got[0], want[0], rtol=0, atol=4e-15)
        np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-14 * np.abs(want[1]).max())
        scale = np.abs(want[2]).max(axis=(-1, -2), keepdims=True)
        np.testing.assert_allclose(got[2], want[2], rtol=0, atol=1e-12 * scale.max())
        assert np.all(np.abs(got[2] - want[2]) <= 1e-12 * scale)
        np.testing.assert_allclose(got[3], want[3], rtol=0, atol=4e-15)
        np.testing.assert_allclose(got[4], det3(want[1]), rtol=1e-12)
        np.testing.assert_allclose(got[5], det3(want[2]), rtol=1e-10)
        np.testing.assert_allclose(got[6], np.trace(want[2], axis1=-2, axis2=-1), rtol=1e-12)
        assert np.array_equal(got[7], U.cholesky3(want[1])[1])
        assert np.array_equal(got[8], U.cholesky3(want[2])[1])
        # without stored covariances the summaries are the same, bit for bit
        lean = kernel(mean, cov, omegas, beacons, heard, 6, model, ukf, store_cov=False)
        assert lean[1].shape[0] == 0 and lean[2].shape[0] == 0
        for a, b in zip(lean[3:], got[3:]):
            assert np.array_equal(a, b)


def test_non_positive_definite_parent_gives_nan_children():
    model, ukf = ModelParams(), U.UKFParams()
    mean = np.zeros((2, 3))
    cov = np.stack([np.eye(3) * 1e-2, -np.eye(3)])
    beacons = np.array([[[3.0, 1.0], [0.0, 4.0]]])
    got = kernel(mean, cov, np.array([-0.1, 0.0, 0.1]), beacons, np.ones((1, 2), bool), 2, model, ukf)
    assert np.all(np.isfinite(got[2][0])) and np.all(np.isnan(got[2][1]))
    assert got[8][0].all() and not got[8][1].any() and not got[7][1].any()


def test_no_beacon_heard_is_prediction_only():
    model, ukf = ModelParams(), U.UKFParams()
    mean = np.array([[0.0, 0.0, 1.0]])
    cov = np.eye(3)[None] * 1e-2
    beacons = np.array([[[3.0, 1.0]]])
    got = kernel(mean, cov, np.array([0.05]), beacons, np.zeros((1, 1), bool), 1, model, ukf)
    np.testing.assert_allclose(got[2], got[1], rtol=1e-14)
    assert np.isinf(got[3]).all()
    skipped = kernel(mean, cov, np.array([0.05]), beacons, np.zeros((1, 1), bool), 1, model, ukf,
                     need_update=False)
    assert np.isnan(skipped[5]).all() and not skipped[8].any() and skipped[7].all()


def test_per_parent_turn_rates_equal_shared_ones():
    """expand_nodes (a row of turn rates per parent) equals expand_level bit for bit when the
    rows are the same, and equals one expand_level call per parent when they differ."""
    from aoa_ipp.planners.lsla_kernel import expand_nodes

    model, ukf = ModelParams(), U.UKFParams()
    rng = np.random.default_rng(9)
    mean, cov, beacons, heard = random_case(rng, 3, 4, 3)
    args = (*kernel_constants(model, ukf, True), True, True)
    omegas = np.linspace(-model.omega_max, model.omega_max, 3)
    shared = expand_level(mean, cov, omegas, beacons, heard, 4, *args)
    rows = expand_nodes(mean, cov, np.tile(omegas, (12, 1)), beacons, heard, 4, *args)
    for a, b in zip(shared, rows):
        assert np.array_equal(a, b, equal_nan=True)
    own = rng.uniform(-model.omega_max, model.omega_max, (12, 2))
    got = expand_nodes(mean, cov, own, beacons, heard, 4, *args)
    for i in range(12):
        one = expand_level(mean[i:i + 1], cov[i:i + 1], own[i], beacons[i // 4:i // 4 + 1],
                           heard[i // 4:i // 4 + 1], 1, *args)
        for a, b in zip(got, one):
            assert np.array_equal(a[i:i + 1], b, equal_nan=True)


@functools.cache
def every_bearing_kernel():
    """The engine as it was before the shared-bearing shortcut: an atan2 for every sigma
    point and beacon (the kernel module's source with the shortcut's condition made false in
    both implementations), compiled as the kernel is. Built once per process; its machine
    code is cached on disk like the kernel's (:func:`recompiled_kernel`), so only the first
    run on a machine (or after a change to a compiled module) pays the compile, tens of
    seconds."""
    return recompiled_kernel({"if _same(dx, dx0) and _same(dy, dy0):": "if False:"}).expand_level


#: where :func:`recompiled_kernel` writes the modified sources (numba caches beside them)
RECOMPILED_DIR = Path(__file__).resolve().parent / "__pycache__" / "recompiled"


def _write_once(directory: Path, stem: str, which: str, source: str) -> Path:
    """``directory/stem.py`` holding ``source``, written atomically unless it already does
    (pytest-xdist workers share it); the files of older names of the same replacements
    and their numba caches are removed first."""
    import os

    path = directory / f"{stem}.py"
    if not path.is_file() or path.read_text(encoding="utf-8") != source:
        directory.mkdir(parents=True, exist_ok=True)
        for old in directory.glob(f"lsla_kernel_{which}_*.py"):  # best effort
            for f in [old, *directory.glob(f"__pycache__/{old.stem}.*")]:
                f.unlink(missing_ok=True)
        tmp = path.with_name(f"{stem}.{os.getpid()}.tmp")
        tmp.write_text(source, encoding="utf-8")
        os.replace(tmp, path)
    return path


def recompiled_kernel(replacements: dict):
    """The kernel module compiled again from its source with ``replacements`` (text: text,
    each present), with the project's numba options (its own decorators, cache included).

    The modified source is written to a file of :data:`RECOMPILED_DIR` and imported from
    there as a module of ``aoa_ipp.planners`` (its relative imports resolve as the
    kernel's), so that numba caches its machine code beside it. Numba checks a cached
    function only against its own file, not against the compiled functions it calls from
    other modules (aoa_ipp/_numba.py); so the file's name holds the digest of the modified
    source and of the source of every compiled module of the project: after a change to any
    of them the name is another one and the kernel is compiled afresh (the files of the
    older name are removed)."""
    import importlib.util
    import inspect
    import sys
    import tempfile

    from aoa_ipp import _numba
    from aoa_ipp.planners import lsla_kernel

    source = inspect.getsource(lsla_kernel)
    for old, new in replacements.items():
        assert old in source
        source = source.replace(old, new)
    which = hashlib.sha256(repr(sorted(replacements.items())).encode()).hexdigest()[:8]
    digest = hashlib.sha256(source.encode())
    for path in _numba.compiled_sources():
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    stem = f"lsla_kernel_{which}_{digest.hexdigest()[:16]}"
    try:
        path = _write_once(RECOMPILED_DIR, stem, which, source)
    except OSError:  # a checkout that cannot be written: the temporary directory
        path = _write_once(Path(tempfile.gettempdir()) / "aoa-ipp-recompiled", stem, which,
                           source)
    spec = importlib.util.spec_from_file_location(f"aoa_ipp.planners.{stem}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # a cached function's environment is found by its name
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("redraw", [True, False])
def test_shared_bearings_change_no_bit(redraw):
    """Bit for bit the kernel that computes every bearing, on random beliefs and on beacons
    placed exactly at a child's predicted x or y (a zero atan2 argument, signed zeros),
    with every combination of stored covariances and updates."""
    model, ukf = ModelParams(), U.UKFParams(redraw=redraw)
    old = every_bearing_kernel()
    rng = np.random.default_rng(7 + redraw)
    omegas = np.linspace(-model.omega_max, model.omega_max, 5)
    mean, cov, beacons, heard = random_case(rng, runs=4, per_run=6, n_beacons=3)
    predicted = kernel(mean, cov, omegas, beacons, heard, 6, model, ukf, need_update=False)[0]
    beacons[0, 0, 0] = predicted[0, 2, 0]   # run 0's beacon 0 at a child's x ...
    beacons[1, 1, 1] = predicted[6, 4, 1]   # ... run 1's beacon 1 at a child's y
    beacons[2, 2] = predicted[12, 0, :2]    # ... run 2's beacon 2 on a child
    beacons[3, 0] = -0.0
    mean[18, :2] = -0.0                     # a parent at (-0, -0) under a beacon at (-0, -0)
    for need_update in (True, False):
        for store_cov in (True, False):
            args = (mean, cov, omegas, beacons, heard, 6, *kernel_constants(model, ukf, True),
                    need_update, store_cov)
            for got, want in zip(expand_level(*args), old(*args)):
                assert got.tobytes() == want.tobytes()
    assert np.isfinite(kernel(mean, cov, omegas, beacons, heard, 6, model, ukf)[5]).any()
