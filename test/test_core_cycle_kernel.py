"""The compiled core of the impedance-planning cycle (core/_cycle_kernel.c) against the numpy reference."""
from __future__ import annotations

import numpy as np
import pytest

from coman_valve_ros import names
from coman_valve_ros.core import cycle_kernel
from coman_valve_ros.core.errors import ModelError, NonFiniteInput
from coman_valve_ros.core.impedance import ImpedanceConfig, ImpedancePlanner, RealizedStiffnessQP
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics

FIELDS = ('K_joint', 'D_joint', 'D_desired', 'K_realized', 'fit_error', 'x_error')


@pytest.fixture(scope='module')
def kin_pair() -> tuple[DualArmKinematics, DualArmKinematics]:
    return DualArmKinematics.from_urdf(), DualArmKinematics.from_urdf()


def _start_posture(kin: DualArmKinematics) -> tuple[list[str], np.ndarray]:
    joint_names = list(kin.joint_names)
    q = np.zeros(len(joint_names))
    idx = {n: i for i, n in enumerate(joint_names)}
    for arm, s in (('left', 1.0), ('right', -1.0)):
        for n, v in zip(names.ARM_JOINTS[arm], (-0.3, 0.1 * s, 0.0, -1.4, 0.0, 0.0, 0.0)):
            q[idx[n]] = v
    return joint_names, q


def test_kernel_is_built_in_this_checkout() -> None:
    """`make setup` (setup.py) builds the kernel; without it the planner silently takes the slower path."""
    assert cycle_kernel.load() is not None, cycle_kernel.UNAVAILABLE_REASON
    assert ImpedancePlanner(DualArmKinematics.from_urdf()).backend == 'c'


@pytest.mark.parametrize('mapping,phase,k_min,loaded', [
    ('paper', 'reach', 10.0, True), ('paper', 'rotate', 10.0, True), ('paper', 'reach', 10.0, False),
    ('realized', 'reach', 10.0, True), ('realized', 'rotate', 10.0, True), ('realized', 'rotate', 10.0, False),
    ('realized', 'reach', 1.0, True), ('realized', 'rotate', 1.0, True)])
def test_kernel_matches_numpy_along_a_random_walk(kin_pair, mapping: str, phase: str, k_min: float,
                                                  loaded: bool) -> None:
    if cycle_kernel.load() is None:
        pytest.skip(cycle_kernel.UNAVAILABLE_REASON)
    kc, kn = kin_pair
    planners = [ImpedancePlanner(k, ImpedanceConfig(mapping=mapping, k_min=k_min, backend=b))
                for k, b in ((kc, 'c'), (kn, 'numpy'))]
    assert [p.backend for p in planners] == ['c', 'numpy']
    joint_names, q = _start_posture(kc)
    kc.update_positions(joint_names, q)
    p, R, _ = kc.hands()
    desired = {a: (p[i] + 0.01 * R[i][:, 0], R[i]) for i, a in enumerate(ARMS)}
    wrench = {'left': np.array([1.0, -2.0, -5.0, 0.1, 0.0, 0.2]), 'right': np.array([-3.0, 1.0, 4.0, 0.0, 0.3, 0.0])}
    rng = np.random.default_rng(11)
    worst = dict.fromkeys(FIELDS, 0.0)
    kept = []
    for _ in range(400):
        q = q + rng.normal(scale=3e-3, size=q.size)        # fast enough that the realized fit takes QP steps
        outs = [pl.cycle((joint_names, q), phase, desired, wrench if loaded else None) for pl in planners]
        for f in FIELDS:
            a, b = (np.asarray(getattr(o, f), dtype=float) for o in outs)
            worst[f] = max(worst[f], float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)))
        assert outs[0].k_x == outs[1].k_x and outs[0].frames == outs[1].frames
        kept.append((outs[0], {f: np.array(getattr(outs[0], f)) for f in FIELDS}))
    assert max(worst.values()) < 1e-9, worst
    # results handed out earlier are never overwritten by later cycles (the kernel's output pool)
    for cyc, copy in kept:
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(cyc, f), copy[f])
    if k_min == 1.0:  # the case meant to exercise the step QP: it ran
        assert planners[0]._qp.last_solver in ('active_set', 'proxqp')


def test_kernel_reports_non_finite_inputs(kin_pair) -> None:
    if cycle_kernel.load() is None:
        pytest.skip(cycle_kernel.UNAVAILABLE_REASON)
    kin = kin_pair[0]
    joint_names, q = _start_posture(kin)
    kin.update_positions(joint_names, q)
    p, R, _ = kin.hands()
    desired = {a: (p[i], R[i]) for i, a in enumerate(ARMS)}
    for mapping in ('paper', 'realized'):
        pl = ImpedancePlanner(kin, ImpedanceConfig(mapping=mapping, backend='c'))
        bad = {'left': np.array([np.nan, 0, 0, 0, 0, 0.0]), 'right': np.zeros(6)}
        for phase in ('reach', 'rotate'):
            with pytest.raises(NonFiniteInput, match='wrenches'):
                pl.cycle((joint_names, q), phase, desired, bad)
        nan_des = {'left': (p[0] * np.nan, R[0]), 'right': desired['right']}
        with pytest.raises(NonFiniteInput):
            pl.cycle((joint_names, q), 'rotate', nan_des, None)
        ok = pl.cycle((joint_names, q), 'reach', desired, {'left': np.zeros(6), 'right': np.zeros(6)})
        assert np.isfinite(ok.K_joint).all() and np.isfinite(ok.D_desired).all()


def test_backend_selection(monkeypatch, kin_pair) -> None:
    kin = kin_pair[0]
    with pytest.raises(ValueError, match='backend'):
        ImpedancePlanner(kin, ImpedanceConfig(backend='fortran'))
    assert ImpedancePlanner(kin, ImpedanceConfig(backend='numpy')).backend == 'numpy'
    assert RealizedStiffnessQP(use_kernel=False)._point is None
    monkeypatch.setattr(cycle_kernel, 'load', lambda: None)
    monkeypatch.setattr(cycle_kernel, 'UNAVAILABLE_REASON', 'not built (test)')
    with pytest.raises(ModelError, match='not built'):
        ImpedancePlanner(kin, ImpedanceConfig(backend='c'))
    assert ImpedancePlanner(kin, ImpedanceConfig(backend='auto')).backend == 'numpy'


def test_block_pool_hands_out_fresh_rows() -> None:
    pool = cycle_kernel.BlockPool(5, n=3)
    rows = [pool.take() for _ in range(7)]
    for a, ptr in rows:
        assert a.shape == (5,) and a.ctypes.data == ptr
    assert len({ptr for _, ptr in rows}) == 7                  # (used-up pools live on with their rows)
    for i, (a, _) in enumerate(rows):
        a[:] = i
    assert [float(a[0]) for a, _ in rows] == list(range(7))


def test_x_errors_fast_path_matches_the_array_expression() -> None:
    """Eq. (6)'s input: the float path (numpy arrays) and the array path (anything else) agree."""
    from coman_valve_ros.core.impedance import _x_errors

    rng = np.random.default_rng(4)
    for _ in range(100):
        p = rng.normal(size=(2, 3))
        dl, dr = (rng.normal(size=3), rng.normal(size=(3, 3))), (rng.normal(size=3), rng.normal(size=(3, 3)))
        ref = np.array([dl[1][:, 0] @ (dl[0] - p[0]), dr[1][:, 0] @ (dr[0] - p[1])])
        np.testing.assert_allclose(_x_errors(p, dl, dr), ref, rtol=1e-12, atol=1e-15)
        as_lists = tuple((v[0].tolist(), v[1].tolist()) for v in (dl, dr))
        np.testing.assert_allclose(_x_errors(p, *as_lists), ref, rtol=1e-12, atol=1e-15)
    nan_left = (np.full(3, np.nan), dl[1])
    out = _x_errors(p, nan_left, dr)
    assert np.isnan(out[0]) and np.isfinite(out[1])


def test_realized_point_clips_the_joint_stiffness_of_compliances_outside_the_bounds(kin_pair) -> None:
    """k = clip(1 / c, k_lo, k_hi) in cvr_realized_point: compliances outside [1/k_hi, 1/k_lo] (a start from
    another loop's bounds) never give a joint stiffness outside the bounds; inside them k = 1 / c exactly, and the
    fit itself (f) is evaluated at the given c, not at the clipped one."""
    import ctypes
    fn = cycle_kernel.load_realized_point()
    assert fn is not None, cycle_kernel.UNAVAILABLE_REASON
    kin = kin_pair[0]
    joint_names, q = _start_posture(kin)
    kin.update_positions(joint_names, q)
    J = np.ascontiguousarray(kin.hands(False, np.zeros((2, 6, 7)))[2])
    K_d = np.ascontiguousarray(np.tile(np.diag([200.0, 200.0, 200.0, 50.0, 50.0, 50.0]), (2, 1, 1)))
    nrm2 = np.einsum('aij,aij->a', K_d, K_d)
    k_lo, k_hi = np.full(7, 10.0), np.array([1000.0, 1000.0, 600.0, 600.0, 300.0, 300.0, 300.0])
    c_lo, c_hi = 1.0 / k_hi, 1.0 / k_lo
    c = np.ascontiguousarray(np.tile(1.0 / np.array([50.0, 80.0, 40.0, 60.0, 30.0, 20.0, 25.0]), (2, 1)))
    c[0, 0], c[0, 4], c[1, 2] = 1.0 / 5000.0, 1.0, 1.0 / 601.0      # stiffer than k_hi, softer than k_lo, just over
    out = np.zeros(cycle_kernel.realized_point_size(2))
    ptr = [a.ctypes.data_as(ctypes.c_void_p) for a in (J, c, K_d, nrm2, k_lo, k_hi, c_lo, c_hi, out)]
    r = fn(2, *ptr)
    assert r in (0, 1)
    k = out[-14:].reshape(2, 7)
    expect = np.clip(1.0 / c, k_lo, k_hi)
    np.testing.assert_allclose(k, expect, rtol=1e-12)
    assert k[0, 0] == 1000.0 and k[0, 4] == 10.0 and k[1, 2] == 600.0
    np.testing.assert_allclose(out[-28:-14].reshape(2, 7), c, rtol=0)             # c is returned as given
    # f at the unclipped c: the reference formula ||(J C J^T)^-1 - K_d||^2 / ||K_d||^2
    f = out[-30:-28]
    for a in range(2):
        Kc = np.linalg.inv(J[a] @ np.diag(c[a]) @ J[a].T)
        assert f[a] == pytest.approx(np.sum((Kc - K_d[a]) ** 2) / nrm2[a], rel=1e-8)
