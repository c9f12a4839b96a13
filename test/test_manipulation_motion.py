"""Phase motions on top of the control core (pure): grasp geometry, CLIK streaming, arcs, follow, errors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coman_valve_ros.core.kinematics import ARMS
from coman_valve_ros.core.rotations import matrix_to_quaternion, quaternion_to_matrix
from coman_valve_ros.manipulation.motion import (ARM_JOINT_NAMES, MotionConfig, MotionPlanner, MotionPlanningError,
                                                 ValveEstimate, plan_grasp_geometry, valve_estimate)
from coman_valve_ros.manipulation.state_machine import State
from coman_valve_ros.simulation.world import DEFAULT_POSTURE

R_FACING = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])   # valve z = torso -x
VALVE = ValveEstimate(np.array([0.30, 0.0, 0.0]), R_FACING, 0.15)
Q0 = np.array([DEFAULT_POSTURE[j] for j in ARM_JOINT_NAMES])


@pytest.fixture(scope='module')
def planner() -> MotionPlanner:
    return MotionPlanner(MotionConfig(arc_centering=2.0 / 3.0))


def run(motion, q_meas=None, dt: float = 0.005):
    t, sp = 0.0, None
    while True:
        sp = motion.step(t, q_meas)
        if motion.done(t):
            return sp
        t += dt


def test_quaternion_round_trip_and_valve_validation() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = quaternion_to_matrix(*q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(quaternion_to_matrix(*matrix_to_quaternion(R)), R, atol=1e-12)
    with pytest.raises(ValueError):
        valve_estimate(np.array([np.nan, 0, 0]), np.array([0, 0, 0, 1.0]), 0.15)
    with pytest.raises(ValueError):
        valve_estimate(np.zeros(3), np.zeros(4), 0.15)
    with pytest.raises(ValueError):
        valve_estimate(np.zeros(3), np.array([0, 0, 0, 1.0]), -1.0)


def test_grasp_geometry_on_rim_tangent_centred_and_tilted() -> None:
    rot = math.pi / 2
    for cen, pitch in ((0.0, 0.0), (0.5, 0.0), (2 / 3, 0.17)):
        geo = plan_grasp_geometry(VALVE, rot, 0.08, cen, pitch)
        for a in ARMS:
            p, R = geo.grasp[a]
            d = p - VALVE.center
            assert abs(np.linalg.norm(d) - 0.15) < 1e-9 and abs(d @ VALVE.R[:, 2]) < 1e-9     # on the rim
            tangent = np.cross(VALVE.R[:, 2], d / np.linalg.norm(d))
            assert abs(abs(tangent @ R[:, 0]) - math.cos(pitch)) < 1e-9                   # x along the tangent
            assert R[:, 2] @ (-VALVE.R[:, 2]) == pytest.approx(math.cos(pitch))              # z into the face
            np.testing.assert_allclose(geo.pregrasp[a][0], p - 0.08 * R[:, 2], atol=1e-12)
        nominal = {'left': math.atan2(np.array([0, 1.0, 0]) @ VALVE.R[:, 1], np.array([0, 1.0, 0]) @ VALVE.R[:, 0])}
        assert geo.angles['left'] == pytest.approx(nominal['left'] - cen * rot)


def test_reach_from_the_start_posture_ends_at_the_pregrasp(planner) -> None:
    m = planner.plan(State.REACHING, Q0, None, VALVE, math.pi / 2)
    assert m.phase == 'reach' and m.duration > 1.5
    sp = run(m)
    L, R = planner.hand_poses(sp.q_d)
    for T, a in ((L, 'left'), (R, 'right')):
        np.testing.assert_allclose(T[:3, 3], planner.geometry.pregrasp[a][0], atol=2e-3)
    lo = np.concatenate([planner.clik.limits[a][0] for a in ARMS])
    hi = np.concatenate([planner.clik.limits[a][1] for a in ARMS])
    assert np.all(sp.q_d >= lo - 1e-9) and np.all(sp.q_d <= hi + 1e-9)
    assert 0.0 < sp.closure[0] < 0.6      # fingers pre-shaped, below the simulator's grasp threshold


def test_stretched_arm_is_preshaped_in_joint_space(planner) -> None:
    m = planner.plan(State.REACHING, np.zeros(14), None, VALVE, math.pi / 2)
    assert m.segments[0].joint is not None
    sp = run(m)
    L, _ = planner.hand_poses(sp.q_d)
    np.testing.assert_allclose(L[:3, 3], planner.geometry.pregrasp['left'][0], atol=3e-3)


def test_grasp_rotate_release_disengage_sequence(planner) -> None:
    m = planner.plan(State.REACHING, Q0, None, VALVE, math.pi / 2)
    q = run(m).q_d
    g = planner.plan(State.GRASPING, q, q, VALVE, math.pi / 2)
    sp = run(g)                                   # no measurement given: follow segments keep the plan
    assert sp.closure == (1.0, 1.0)
    q = sp.q_d
    r = planner.plan(State.ROTATING, q, q, VALVE, math.pi / 2, sp.closure)
    assert r.take_reset_flag() and not r.take_reset_flag()
    start = {a: planner.hand_goal[a][0].copy() for a in ARMS}
    half = r.step(r.segments[0].duration / 2)
    for T, a in ((half.left, 'left'), (half.right, 'right')):
        # hands carried rigidly about the valve axis: same distance from the axis, same axial offset
        d0, d1 = start[a] - VALVE.center, T[:3, 3] - VALVE.center
        assert np.linalg.norm(d1) == pytest.approx(np.linalg.norm(d0), abs=1e-9)
        assert d1 @ VALVE.R[:, 2] == pytest.approx(d0 @ VALVE.R[:, 2], abs=1e-9)
    assert half.progress == pytest.approx(math.pi / 4, abs=1e-6)
    end = run(r)
    assert end.progress == pytest.approx(math.pi / 2) and end.closure == (1.0, 1.0)
    rel = run(planner.plan(State.RELEASING, end.q_d, end.q_d, VALVE, math.pi / 2, end.closure))
    assert rel.closure == (0.0, 0.0)
    dis = planner.plan(State.DISENGAGING, rel.q_d, rel.q_d, VALVE, math.pi / 2)
    before = {a: planner.hand_poses(rel.q_d)[k][:3, 3] for k, a in enumerate(ARMS)}
    fin = dis.final
    for a in ARMS:
        assert np.linalg.norm(fin[a][0] - before[a]) == pytest.approx(0.12, abs=1e-6)   # retreat distance


def test_follow_segment_tracks_the_measured_arm(planner) -> None:
    m = planner.plan(State.REACHING, Q0, None, VALVE, math.pi / 2)
    q = run(m).q_d
    g = planner.plan(State.GRASPING, q, q, VALVE, math.pi / 2)
    t_close = g.segments[0].duration + 0.1
    q_meas = q + 0.02
    sp = g.step(t_close, q_meas)
    np.testing.assert_allclose(sp.q_d, q_meas)
    np.testing.assert_allclose(sp.qd_d, 0.0)


def test_unreachable_and_missing_inputs_raise(planner) -> None:
    far = ValveEstimate(np.array([1.5, 0.0, 0.0]), R_FACING, 0.15)
    with pytest.raises(MotionPlanningError, match='not reachable'):
        planner.plan(State.REACHING, Q0, None, far, math.pi / 2)
    with pytest.raises(MotionPlanningError, match='no valve data'):
        planner.plan(State.REACHING, Q0, None, None, math.pi / 2)
    with pytest.raises(MotionPlanningError, match='no valid joint configuration'):
        planner.plan(State.GRASPING, None, None, VALVE, math.pi / 2)
    fresh = MotionPlanner(kin=planner.kin)
    with pytest.raises(MotionPlanningError, match='reach the valve first'):
        fresh.plan(State.GRASPING, Q0, None, VALVE, math.pi / 2)


def test_regrasp_moves_the_grasp_along_the_rim_and_keeps_an_approach(planner) -> None:
    planner = MotionPlanner(kin=planner.kin)        # default: arc centred on 3/9 o'clock
    m = planner.plan(State.REACHING, Q0, None, VALVE, math.pi / 2)
    q = run(m).q_d
    g = planner.plan(State.GRASPING, q, q, VALVE, math.pi / 2)
    assert g.in_approach(0.1) and not g.in_approach(g.duration - 0.01)
    before = dict(planner.geometry.angles)
    r = planner.regrasp(q, math.pi / 2, 1)
    after = planner.geometry.angles
    for a in ARMS:      # first against the turn (the arc stays reachable), by regrasp_shift
        assert after[a] - before[a] == pytest.approx(-planner.config.regrasp_shift)
    assert r.state == State.GRASPING and len(r.segments) == len(g.segments) + 2
    t_app = sum(s.duration for s in r.segments[:3])
    assert r.in_approach(t_app - 0.05) and not r.in_approach(0.1)
    sp = run(r)
    L, _ = planner.hand_poses(sp.q_d)
    np.testing.assert_allclose(L[:3, 3], planner._squeezed(planner.geometry.grasp)['left'][0], atol=3e-3)


def test_a_regrasp_from_closed_hands_opens_them_in_place_before_backing_out(planner) -> None:
    """A grasp that closed one hand on the rim and the other on air: backing out with the closed hand still on
    the rim dragged the wheel along (30-34 N along hand z, safety faults). The hands open where they are first,
    as a Release does, then the re-grasp goes on as from open hands."""
    planner = MotionPlanner(kin=planner.kin)
    q = run(planner.plan(State.REACHING, Q0, None, VALVE, math.pi / 2)).q_d
    g = planner.plan(State.GRASPING, q, q, VALVE, math.pi / 2)
    sp = run(g)
    assert sp.closure == (1.0, 1.0)
    r = planner.regrasp(sp.q_d, math.pi / 2, 1, closure=sp.closure)
    c = planner.config
    opening = c.open_duration + c.release_settle
    assert len(r.segments) == len(g.segments) + 4
    start = r.step(0.0, sp.q_d)
    for t in (0.5 * c.open_duration, opening - 0.01):     # the hands stay put while they open
        p = r.step(t, sp.q_d)
        np.testing.assert_allclose(p.left[:3, 3], start.left[:3, 3], atol=1e-6)
    assert r.step(opening - 0.01, sp.q_d).closure == (c.approach_closure,) * 2
    assert not r.in_approach(opening - 0.01)
    # (from open hands, a blocked approach: no opening, see test_regrasp_moves_the_grasp_along_the_rim...)


def test_spoke_memory_advances_with_the_measured_turn_and_grasps_clear_of_it(planner) -> None:
    p = MotionPlanner(MotionConfig(), kin=planner.kin)
    rot = math.radians(60.0)
    m = p.plan(State.REACHING, Q0, None, VALVE, rot)
    assert p.grasp_shift == 0.0                     # nothing felt yet: the nominal plan
    q = run(m).q_d
    p.plan(State.GRASPING, q, q, VALVE, rot)
    right = p.rim_angle(p.geometry.grasp['right'][0])
    # The right approach is blocked; no moment (side unclear): the spoke is remembered at the hand.
    r = p.regrasp(q, rot, 1, 0.0, 'right', np.array([0.0, 0.0, -15.0, 0.0, 0.0, 0.0]))
    assert p.known_spokes() == [pytest.approx(right)]
    assert p.spoke_clearance(p.geometry) >= p.config.spoke_clearance - 1e-6
    assert 0.0 < abs(p.grasp_shift) <= p.config.max_grasp_shift
    sp = run(r)
    rt = run(p.plan(State.ROTATING, sp.q_d, sp.q_d, VALVE, rot, sp.closure))
    p.plan(State.RELEASING, rt.q_d, rt.q_d, VALVE, rot, rt.closure)
    # The turn measured from the hands (CLIK set-points here) advances the remembered spoke.
    assert p.turned_total == pytest.approx(rot, abs=math.radians(1.0))
    assert p.known_spokes()[0] == pytest.approx(right + p.turned_total, abs=1e-9)
    # Next Reach: the grasp avoids the advanced spoke (here the nominal one is already clear: no shift).
    p.plan(State.REACHING, Q0, None, VALVE, rot)
    assert p.spoke_clearance(p.geometry) >= p.config.spoke_clearance - 1e-6
    # A spoke at the nominal left grasp: the Reach plan moves both grasp points off it, reachable.
    p.forget_spokes()
    nominal = p.grasp_geometry(VALVE, rot)
    p.spokes = [(p.rim_angle(nominal.grasp['left'][0]), 0.0)]
    p.plan(State.REACHING, Q0, None, VALVE, rot)
    assert abs(p.grasp_shift) >= p.config.spoke_clearance - 1e-6
    assert p.spoke_clearance(p.geometry) >= p.config.spoke_clearance - 1e-6
    # Another valve (centre moved > 5 cm): the memory is cleared.
    other = ValveEstimate(VALVE.center + np.array([0.0, 0.0, 0.06]), VALVE.R, VALVE.radius)
    p.plan(State.REACHING, Q0, None, other, rot)
    assert p.known_spokes() == [] and p.turned_total == 0.0


def test_batched_clik_matches_the_per_arm_clamped_clik(planner: MotionPlanner) -> None:
    """PhaseMotion.step's two-arm CLIK gives the per-arm clamped CLIK's joint velocities, also when joints sit
    at or run into their limits (the clamping iterations differ between the arms)."""
    from coman_valve_ros.manipulation.motion import clamped_clik_velocity, clamped_clik_velocity_both

    clik, kin = planner.clik, planner.kin
    lo = np.stack([clik.limits[a][0] for a in ARMS])
    hi = np.stack([clik.limits[a][1] for a in ARMS])
    qd_max = np.stack([clik.qdot_max[a] for a in ARMS])
    rng = np.random.default_rng(3)
    clamped = 0
    for i in range(60):
        q = lo + (hi - lo) * rng.uniform(0.02, 0.98, size=(2, 7))
        if i % 3 == 0:       # some joints exactly at a limit, others just inside
            q[:, rng.integers(0, 7, 3)] = lo[:, :3] if i % 2 else hi[:, :3]
        kin.set_arm_q('left', q[0])
        kin.set_arm_q('right', q[1])
        P, Rs, Js = kin.hands()
        p_d = P + rng.normal(scale=0.05, size=(2, 3))
        R_d = np.stack([quaternion_to_matrix(*rng.normal(size=4)) for _ in range(2)])
        ff = rng.normal(scale=0.1, size=(2, 6))
        both = clamped_clik_velocity_both(clik.gains, q, (P, Rs, Js), p_d, R_d, ff, 0.001, lo, hi, qd_max)
        for k, a in enumerate(ARMS):
            one = clamped_clik_velocity(clik, a, q[k], (P[k], Rs[k], Js[k]), p_d[k], R_d[k], ff[k], 0.001)
            np.testing.assert_allclose(both[k], one, rtol=1e-9, atol=1e-12)
            clamped += int(np.any((q[k] <= lo[k] + 1e-9) | (q[k] >= hi[k] - 1e-9)))
    assert clamped > 10


def test_perceived_spokes_seed_the_memory_and_the_first_grasp_clears_them(planner) -> None:
    """The sim's wheel at angle 0 has spokes at 12, 4 and 8 o'clock; the nominal grasp for a 60 deg turn puts
    a hand on one. Seen by perception (ValveEstimate.spokes, about R's z from its x), they are avoided from the
    first grasp; once the valve has turned, a stale estimate (odometry carries it) no longer seeds them."""
    import dataclasses

    spokes = tuple(math.radians(90.0 + 120.0 * k) for k in range(3))
    seen = dataclasses.replace(VALVE, spokes=spokes)
    blind = MotionPlanner(MotionConfig(), kin=planner.kin)
    blind.plan(State.REACHING, Q0, None, VALVE, math.radians(60.0))
    assert not blind.known_spokes() and blind.spoke_clearance(blind.geometry) == math.inf
    blind.spokes = [(s, 0.0) for s in (0.0, math.radians(120.0), math.radians(-120.0))]
    assert blind.spoke_clearance(blind.geometry) < math.radians(5.0)      # the blind plan meets a spoke
    p = MotionPlanner(MotionConfig(), kin=planner.kin)
    p.plan(State.REACHING, Q0, None, seen, math.radians(60.0))
    known = sorted(math.degrees(a) for a in p.known_spokes())
    assert known == pytest.approx([-120.0, 0.0, 120.0], abs=1e-6)   # rim angles, from 12 o'clock
    assert p.spoke_clearance(p.geometry) >= p.config.spoke_clearance - 1e-6
    p.turned_total = math.radians(60.0)
    p.spokes = []
    assert not p.see_spokes(seen)


def test_rotate_samples_the_rigidly_carried_start_poses(planner) -> None:
    """The Rotate timeline's 1 kHz sampler (scalar fast path) carries both start poses rigidly about the valve
    axis by the arc's angle, with v = w x (p - c) and w = axis * theta_dot."""
    from coman_valve_ros.core.kinematics import axis_angle_matrix

    sp = run(planner.plan(State.REACHING, Q0, None, VALVE, math.pi / 2))
    sp = run(planner.plan(State.GRASPING, sp.q_d, sp.q_d, VALVE, math.pi / 2))
    rot = planner.plan(State.ROTATING, sp.q_d, sp.q_d, VALVE, math.pi / 2, (1.0, 1.0))
    arc = next(s.sampler.__self__ for s in rot.segments if hasattr(s.sampler, '__self__'))
    c, axis = arc.arc.center, arc.arc.axis
    for t in np.linspace(0.0, arc.duration, 7):
        th, thd, _ = arc.angle(t)
        Rz = axis_angle_matrix(axis, th)
        got = arc.sample(t)
        for a in ARMS:
            p0, R0 = arc.start[a]
            p = c + Rz @ (p0 - c)
            np.testing.assert_allclose(got[a][0], p, atol=1e-12)
            np.testing.assert_allclose(got[a][1], Rz @ R0, atol=1e-12)
            np.testing.assert_allclose(got[a][2], np.cross(axis * thd, p - c), atol=1e-12)
            np.testing.assert_allclose(got[a][3], axis * thd, atol=1e-12)
    assert abs(arc.angle(arc.duration)[0]) > 0.5


@pytest.mark.parametrize('backend', ['c', 'numpy'])
def test_clik_gains_set_at_run_time_are_the_gains_the_planner_is_built_with(backend: str) -> None:
    """manipulation_node's clik_gain / null_gain parameters: set between motions they act like gains given at
    construction, on both CLIK paths (they were accepted and ignored)."""
    def middle_of_reach(p: MotionPlanner) -> np.ndarray:
        m = p.plan(State.REACHING, Q0, None, VALVE, math.pi / 2)
        t, sp = 0.0, None
        while t < 0.6 * m.duration:
            sp = m.step(t)
            t += 0.005
        return sp.q_d
    reference = middle_of_reach(MotionPlanner(MotionConfig(backend=backend)))
    changed = MotionPlanner(MotionConfig(backend=backend))
    changed.set_clik_gains(2.0, 0.0)
    built = MotionPlanner(MotionConfig(backend=backend, clik_gain=2.0, null_gain=0.0))
    q_changed, q_built = middle_of_reach(changed), middle_of_reach(built)
    np.testing.assert_array_equal(q_changed, q_built)
    assert np.abs(q_changed - reference).max() > 1e-4
    with pytest.raises(ValueError, match='CLIK gains'):
        changed.set_clik_gains(float('nan'), 0.0)



def test_a_rotate_whose_arc_end_is_out_of_reach_turns_what_is_reachable() -> None:
    """Refused for a few cm at its end, a Rotate turned nothing and ended the mission (Monte Carlo: 'end of the
    arc not reachable by the right arm', 12 mm off). It turns the largest reachable fraction of the angle
    instead (the next cycle turns the rest); with none reachable it is still refused, saying so."""
    p = MotionPlanner(MotionConfig(arc_centering=2.0 / 3.0))
    q = run(p.plan(State.REACHING, Q0, None, VALVE, math.pi / 2)).q_d
    grasp = p.plan(State.GRASPING, q, q, VALVE, math.pi / 2)
    sp = run(grasp)
    r = p.plan(State.ROTATING, sp.q_d, sp.q_d, VALVE, math.radians(150.0), sp.closure)
    assert math.radians(75.0) - 1e-9 <= r.rotation < math.radians(150.0)
    end = run(r)
    assert end.progress == pytest.approx(r.rotation)
    p._check_reachable(State.ROTATING, sp.q_d, r.final, 'the shortened arc end')     # raises if not
    p.hand_goal, p._last_motion = None, grasp
    r = p.plan(State.ROTATING, sp.q_d, sp.q_d, VALVE, math.radians(60.0), sp.closure)
    assert r.rotation == pytest.approx(math.radians(60.0))                              # reachable: as asked
    p.hand_goal, p._last_motion = None, grasp
    with pytest.raises(MotionPlanningError, match='nor 50% of the turn'):
        p.plan(State.ROTATING, sp.q_d, sp.q_d, VALVE, math.radians(250.0), sp.closure)


def test_a_clear_grasp_for_part_of_the_turn_beats_a_grasp_on_a_spoke(planner, monkeypatch) -> None:
    """Spokes known: a grasp clear of them whose arc end is reachable only for part of the turn (the Rotate
    then turns that part) is chosen before one on a spoke that reaches the whole arc; the one on the spoke is
    the last resort, and none at all raises."""
    import coman_valve_ros.manipulation.motion as motion_module
    p = MotionPlanner(MotionConfig(), kin=planner.kin)
    rot = math.radians(60.0)
    nominal = p.grasp_geometry(VALVE, rot)
    p.valve = VALVE
    p.spokes = [(p.rim_angle(nominal.grasp['left'][0]), 0.0)]     # a spoke at the nominal left grasp
    tried: list[tuple[float, bool, float, float]] = []      # (shift, clear, arc angle, clearance) in order

    def fake(motion, q0, valve, Re, batch, errors, check_arc, memo=None):
        angle = math.acos(max(-1.0, min(1.0, (np.trace(Re) - 1.0) / 2.0)))
        for s, geo, _ in batch:
            gap = p.spoke_clearance(geo)
            clear = gap >= p.config.spoke_clearance - 1e-6
            tried.append((s, clear, angle, gap))
            if fake.reach(clear, angle):
                return geo, s
            errors.append('unreachable')
        return None

    # Only grasps on the spoke reach the whole arc; clear ones reach 70 % of it.
    fake.reach = lambda clear, angle: (not clear) or angle <= 0.7 * rot + 1e-9
    monkeypatch.setattr(p, '_first_reachable_grasp', fake)
    geo, shift = p.choose_grasp(State.REACHING, Q0, VALVE, rot)
    assert p.spoke_clearance(geo) >= p.config.spoke_clearance - 1e-6
    assert tried[-1][2] == pytest.approx(0.7 * rot) and tried[-1][1]
    assert all(clear for _, clear, _, _ in tried)                  # no grasp on the spoke was even tried
    assert motion_module.ROTATE_FRACTIONS[:3] == (0.9, 0.8, 0.7)
    # No clear grasp reachable at any fraction: the one on the spoke with the most clearance, for the whole arc.
    tried.clear()
    fake.reach = lambda clear, angle: not clear
    geo, shift = p.choose_grasp(State.REACHING, Q0, VALVE, rot)
    assert p.spoke_clearance(geo) < p.config.spoke_clearance and tried[-1][2] == pytest.approx(rot)
    unclear = [gap for _, clear, _, gap in tried if not clear]
    assert unclear[0] == pytest.approx(max(unclear))
    fake.reach = lambda clear, angle: False
    with pytest.raises(MotionPlanningError, match='no reachable grasp'):
        p.choose_grasp(State.REACHING, Q0, VALVE, rot)
