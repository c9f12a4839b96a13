"""The compiled streaming CLIK step (core/_clik_kernel.c) against its numpy reference (manipulation.motion)."""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from coman_valve_ros.core import cycle_kernel
from coman_valve_ros.core.errors import ModelError
from coman_valve_ros.core.kinematics import ARMS
from coman_valve_ros.manipulation.motion import (ARM_JOINT_NAMES, CompiledClikStep, MotionConfig, MotionPlanner,
                                                 MotionPlanningError, ValveEstimate, clamped_clik_velocity_both,
                                                 quaternion_to_matrix)
from coman_valve_ros.manipulation.state_machine import State
from coman_valve_ros.simulation.world import DEFAULT_POSTURE

R_FACING = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])   # valve z = torso -x
VALVE = ValveEstimate(np.array([0.30, 0.0, 0.0]), R_FACING, 0.15)
Q0 = np.array([DEFAULT_POSTURE[j] for j in ARM_JOINT_NAMES])

needs_kernel = pytest.mark.skipif(cycle_kernel.load_clik_step() is None,
                                  reason=str(cycle_kernel.UNAVAILABLE_REASON))


@pytest.fixture(scope='module')
def planner() -> MotionPlanner:
    return MotionPlanner(MotionConfig(arc_centering=2.0 / 3.0, backend='numpy'))


def _limits(planner: MotionPlanner) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    clik = planner.clik
    return (np.stack([clik.limits[a][0] for a in ARMS]), np.stack([clik.limits[a][1] for a in ARMS]),
            np.stack([clik.qdot_max[a] for a in ARMS]))


def test_clik_kernel_is_built_in_this_checkout() -> None:
    """`make setup` builds it; without it manipulation_node streams on the numpy path, ~5x slower."""
    assert cycle_kernel.load_clik_step() is not None, cycle_kernel.UNAVAILABLE_REASON
    assert MotionPlanner(MotionConfig()).backend == 'c'


@needs_kernel
def test_chain_fk_matches_pinocchio(planner: MotionPlanner) -> None:
    kin = planner.kin
    chains = cycle_kernel.pack_chains(kin.chains)
    fk = cycle_kernel.load_chain_fk()
    lo, hi, _ = _limits(planner)
    rng = np.random.default_rng(5)
    out = np.empty(108)
    for _ in range(50):
        q = lo + (hi - lo) * rng.uniform(size=(2, 7))
        fk(chains.ctypes.data, q.ctypes.data, out.ctypes.data)
        kin.set_arm_q('left', q[0])
        kin.set_arm_q('right', q[1])
        P, Rs, Js = kin.hands()
        for i in range(2):
            blk = out[54 * i:54 * (i + 1)]
            np.testing.assert_allclose(blk[:3], P[i], atol=1e-12)
            np.testing.assert_allclose(blk[3:12].reshape(3, 3), Rs[i], atol=1e-12)
            np.testing.assert_allclose(blk[12:].reshape(6, 7), Js[i], atol=1e-12)


def _random_targets(rng, P: np.ndarray, Rs: np.ndarray, case: int) -> tuple[np.ndarray, np.ndarray]:
    """Targets near and far: small offsets, random orientations, and rotation errors at 0, 90 and ~180 deg (not
    exactly 180: there the sign of the rotation vector is a free choice, which pin.log3 and the kernel make
    differently)."""
    p_d = P + rng.normal(scale=0.05 if case % 2 else 0.005, size=(2, 3))
    if case % 5 == 0:
        R_d = np.stack([quaternion_to_matrix(*rng.normal(size=4)) for _ in range(2)])
    else:
        ang = (0.0, math.pi / 2, math.pi - 1e-7, math.pi - 1e-10, 2.6)[case % 5 - 1 if case % 5 else 0]
        axes = rng.normal(size=(2, 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        R_d = np.stack([pin.exp3(ang * a) @ Rs[i] for i, a in enumerate(axes)])
    return p_d, R_d


@needs_kernel
def test_clik_step_matches_the_numpy_reference(planner: MotionPlanner) -> None:
    """Joint velocities and the integrated step agree to 1e-9 for random configurations (some joints at or
    running into their limits, some near the stretched-arm singularity), targets and feed-forward twists,
    rotation errors up to 180 deg included."""
    clik, kin = planner.clik, planner.kin
    lo, hi, qd_max = _limits(planner)
    k = CompiledClikStep(clik)
    rng = np.random.default_rng(3)
    clamped = near_singular = 0
    for i in range(300):
        q = lo + (hi - lo) * rng.uniform(0.02, 0.98, size=(2, 7))
        if i % 3 == 0:       # some joints exactly at a limit, others just inside
            q[:, rng.integers(0, 7, 3)] = lo[:, :3] if i % 2 else hi[:, :3]
        if i % 7 == 0:       # stretched elbows: the damped region of the SR inverse
            q[:, 3] = np.clip(rng.normal(scale=0.02, size=2), lo[:, 3], hi[:, 3])
        kin.set_arm_q('left', q[0])
        kin.set_arm_q('right', q[1])
        P, Rs, Js = kin.hands()
        p_d, R_d = _random_targets(rng, P, Rs, i)
        ff = rng.normal(scale=0.1, size=(2, 6))
        dt = (0.0, 0.001, 0.005)[i % 3]
        ref = clamped_clik_velocity_both(clik.gains, q, (P, Rs, Js), p_d, R_d, ff, dt, lo, hi, qd_max)
        k.q[:] = q.reshape(14)
        for a in range(2):
            k.set_target(a, (p_d[a], R_d[a], ff[a, :3], ff[a, 3:]))
        assert k.run(dt)
        np.testing.assert_allclose(k.out[14:28].reshape(2, 7), ref, rtol=1e-9, atol=1e-10, err_msg=f'case {i}')
        np.testing.assert_allclose(k.out[:14].reshape(2, 7), np.clip(q + dt * ref, lo, hi), rtol=0, atol=1e-12)
        clamped += int(np.any((q <= lo + 1e-9) | (q >= hi - 1e-9)))
        near_singular += int(min(np.linalg.svd(J, compute_uv=False)[-1] for J in Js) < clik.gains.sigma_eps)
    assert clamped > 50 and near_singular > 5


@needs_kernel
def test_phase_motions_agree_between_backends() -> None:
    """Reach, Grasp and Rotate streamed on both paths give the same set-points (to 1e-9 rad)."""
    runs = {}
    for backend in ('c', 'numpy'):
        mp = MotionPlanner(MotionConfig(arc_centering=2.0 / 3.0, backend=backend))
        qs = []
        motion = mp.plan(State.REACHING, Q0, None, VALVE, math.pi / 2)
        for nxt in (State.GRASPING, State.ROTATING, None):
            assert motion.backend == backend
            t = 0.0
            while True:
                sp = motion.step(t)
                qs.append(np.concatenate((sp.q_d, sp.qd_d)))
                if motion.done(t):
                    break
                t += 0.004
            if nxt is not None:
                motion = mp.plan(nxt, sp.q_d, sp.q_d, VALVE, math.pi / 2,
                                 (1.0, 1.0) if nxt == State.ROTATING else (0.0, 0.0))
        runs[backend] = np.array(qs)
    assert runs['c'].shape == runs['numpy'].shape and len(runs['c']) > 1000
    np.testing.assert_allclose(runs['c'], runs['numpy'], rtol=0, atol=1e-9)


@needs_kernel
@pytest.mark.parametrize('backend', ['c', 'numpy'])
def test_non_finite_target_names_the_arm(backend: str) -> None:
    mp = MotionPlanner(MotionConfig(arc_centering=2.0 / 3.0, backend=backend))
    motion = mp.plan(State.REACHING, Q0, None, VALVE, math.pi / 2)
    motion.step(0.0)
    seg = motion.segments[-1]
    good = seg.sampler

    def broken(t: float):
        out = dict(good(t))
        p, R, v, w = out['right']
        out['right'] = (p * np.nan, R, v, w)
        return out
    for s in motion.segments:
        s.sampler, s.block = broken, None       # (the Python sampler: the compiled one has no NaN to produce)
    q_before = motion._q['right'].copy()
    with pytest.raises(MotionPlanningError, match='non-finite right hand target'):
        motion.step(0.01)
    np.testing.assert_array_equal(motion._q['right'], q_before)     # the set-point is kept


def test_backend_selection(monkeypatch) -> None:
    with pytest.raises(ValueError, match='backend'):
        MotionPlanner(MotionConfig(backend='fortran'))
    assert MotionPlanner(MotionConfig(backend='numpy')).backend == 'numpy'
    monkeypatch.setattr(cycle_kernel, 'load_clik_step', lambda: None)
    monkeypatch.setattr(cycle_kernel, 'UNAVAILABLE_REASON', 'not built (test)')
    with pytest.raises(ModelError, match='not built'):
        MotionPlanner(MotionConfig(backend='c'))
    mp = MotionPlanner(MotionConfig(backend='auto'))
    assert mp.backend == 'numpy'
    assert mp.plan(State.REACHING, Q0, None, VALVE, math.pi / 2).backend == 'numpy'


@needs_kernel
def test_compiled_samplers_match_the_python_timelines() -> None:
    """cvr_sample_targets gives each segment's Python sampler (quintics, holds, the Rotate arc), before, inside
    and after the segment."""
    mp = MotionPlanner(MotionConfig(arc_centering=2.0 / 3.0, backend='c'))
    k = mp._compiled
    motions = [mp.plan(State.REACHING, Q0, None, VALVE, math.pi / 2)]
    kinds = set()
    for nxt in (State.GRASPING, State.ROTATING, State.RELEASING, State.DISENGAGING):
        m = motions[-1]
        t, sp = 0.0, None
        while not m.done(t):
            sp = m.step(t)
            t += 0.01
        motions.append(mp.plan(nxt, sp.q_d, sp.q_d, VALVE, math.pi / 2, (1.0, 1.0)))
    for m in motions:
        for seg in m.segments:
            if seg.block is None:
                assert seg.joint is not None            # only the joint-space pre-shape has none
                continue
            kinds.add(int(seg.block[0]))
            for t in (-0.1, 0.0, 0.3 * seg.duration, 0.77 * seg.duration, seg.duration, seg.duration + 0.5):
                assert k.sample(seg.block_ptr, t)
                ref = seg.sampler(t)
                for i, a in enumerate(('left', 'right')):
                    got = k.targets[i]
                    np.testing.assert_allclose(got[:3], ref[a][0], atol=1e-12)
                    np.testing.assert_allclose(got[3:12].reshape(3, 3), ref[a][1], atol=1e-12)
                    np.testing.assert_allclose(got[12:15], ref[a][2], atol=1e-12)
                    np.testing.assert_allclose(got[15:18], ref[a][3], atol=1e-12)
    assert kinds == {1, 2}
