"""The IK stance evaluator on the real COMAN model: whole-arc feasibility, checked by forward kinematics."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coman_valve_ros.core.kinematics import DualArmKinematics
from coman_valve_ros.walking.ik_evaluator import (TASK_TARGETS, IkEvaluatorConfig, IkStanceEvaluator,
                                                  manipulation_task_targets)
from coman_valve_ros.walking.placement import (PlacementConfig, build_placement_problem, plan_placement,
                                               valve_in_stance_torso)
from test_walking_placement import facing_valve


@pytest.fixture(scope='module')
def kin():
    return DualArmKinematics.from_urdf()


def torso_in_base(kin) -> np.ndarray:
    p, R = kin.torso_pose_in_base()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def test_planned_stance_makes_the_whole_90deg_arc_ik_feasible(kin):
    evaluator = IkStanceEvaluator(kin)
    valve = facing_valve([1.2, 0.3, 0.0], yaw=0.3)   # 1.2 m ahead, off to the left, face turned
    problem = build_placement_problem(valve, torso_in_base(kin), math.pi / 2)
    result = plan_placement(problem, evaluator, PlacementConfig())
    assert result.feasible, result.evaluation.reason
    assert result.evaluation.arc_fraction == 1.0
    # Independent check: forward kinematics of the returned joint solutions hit every task pose.
    seen = valve_in_stance_torso(problem, result.displacement)
    targets = manipulation_task_targets(seen, math.pi / 2, evaluator.config.arc_samples)
    for arm, q_seq in zip(('left', 'right'), result.evaluation.joint_solutions):
        wanted = targets[arm][:-1]                        # without the disengage retreat (not checked)
        assert len(q_seq) == len(wanted)
        lo, hi = kin.joint_limits(arm)
        for q, (p_d, R_d) in zip(q_seq, wanted):
            assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
            p, R, _ = kin.chains[arm].fk(q)
            assert np.linalg.norm(p - p_d) < 1.5e-3
            assert math.degrees(np.arccos(np.clip((np.trace(R_d.T @ R) - 1) / 2, -1, 1))) < 0.6
        # continuity along the arc
        assert np.max(np.abs(np.diff(q_seq[1:], axis=0))) <= evaluator.config.max_joint_jump
    assert result.evaluation.joint_limit_margin >= 0.0 and result.evaluation.manipulability > 0.0
    assert result.elapsed < 30.0


def test_out_of_reach_and_partial_arcs_are_reported(kin):
    evaluator = IkStanceEvaluator(kin, config=IkEvaluatorConfig(arc_samples=6))
    # far: out of reach; close: the right hand cannot follow the end of a 90 deg arc (measured: 5/6 of it)
    far, high = facing_valve([1.0, 0.0, 0.0], 0.0), facing_valve([0.3, 0.0, 0.0], 0.0)
    out = evaluator.evaluate_batch([far, high], math.pi / 2)
    assert not out[0].feasible and 'target 1 beyond the stretched arm' in out[0].reason
    assert out[0].arc_fraction == 0.0
    assert not out[1].feasible and 0.0 < out[1].arc_fraction < 1.0, out[1]
    assert set(TASK_TARGETS) == {'manipulation', 'core'}


def test_a_coordinate_search_result_is_pinned(kin):
    """The stance, the candidates evaluated and the score of one search (a refactoring of the search or of the
    batched IK must give them bit for bit; the figures are of main at 41f5a7f with nominal_distance 0.32)."""
    valve = facing_valve([0.9, -0.2, 0.1], yaw=-0.2)
    problem = build_placement_problem(valve, torso_in_base(kin), math.pi / 2)
    result = plan_placement(problem, IkStanceEvaluator(kin), PlacementConfig())
    assert (result.params.distance, result.params.lateral, result.params.heading) == (0.35, 0.0, 0.0)
    assert result.feasible and result.evaluated == 33
    assert result.score == pytest.approx(0.172799, abs=1e-6)
