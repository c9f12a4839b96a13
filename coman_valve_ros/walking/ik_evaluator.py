"""The IK stance evaluator: can both arms do pre-grasp, grasp and the *whole* arc from a candidate stance?

Which hand poses the task needs comes from a :data:`TaskTargets` function: ``manipulation`` (default, the poses
manipulation_node commands) or ``core`` (``core.grasp_planner.plan_grasps``); both are in :data:`TASK_TARGETS`.

Pure module (no rclpy). For each candidate valve pose (in the torso frame of the robot standing at the candidate
stance) the task is turned into an ordered list of hand targets per arm - pre-grasp, grasp, then
``arc_samples`` poses along the turn (evenly in time, the last at the end of the turn) - by a
:data:`TaskTargets` function, and solved with the control core's CLIK (``DualArmClik.solve_batch``, vectorised
over all candidates of a sweep):

* the pre-grasp from a nominal "ready" posture, every later target warm-started from the previous solution;
  where the warm start gets stuck in a CLIK local minimum, ``restarts`` random restarts are tried,
* a joint jump larger than ``max_joint_jump`` between consecutive arc samples counts as a failure: the arm must
  follow the arc continuously, as the manipulation node's CLIK will, not just reach isolated points.

A candidate is feasible only if every target of both arms converged. Its metrics are the smallest normalised
joint-limit margin ``min(q - lo, hi - q) / (hi - lo)`` and the smallest Yoshikawa manipulability
``sqrt(det(J J^T))`` over all samples and both arms.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from coman_valve_ros.core.clik import DualArmClik
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
from coman_valve_ros.walking.placement import CandidateEvaluation, ValveEstimate

HandPose = tuple[np.ndarray, np.ndarray]  # (p [3] [m], R [3, 3]) in torso
# valve (torso), rotation [rad], number of arc samples -> per arm, the ordered targets
TaskTargets = Callable[[ValveEstimate, float, int], Mapping[str, Sequence[HandPose]]]

# A forward-reaching posture (elbows bent, forearms forward) used as the pre-grasp IK seed [rad].
READY_POSTURE = {
    'left': np.array([-0.6, 0.2, 0.0, -1.0, 0.0, 0.0, 0.0]),
    'right': np.array([-0.6, -0.2, 0.0, -1.0, 0.0, 0.0, 0.0]),
}


@dataclass(frozen=True)
class IkEvaluatorConfig:
    """arc_samples [-]: poses along the arc, ends included; tol_pos [m], tol_rot [rad]: IK tolerances;
    max_iter [-]: CLIK iterations per target; restarts [-]: random restarts where a warm-started solve fails;
    max_joint_jump [rad]: largest joint change between consecutive arc samples; check_disengage: also require
    the disengage retreat after the release (off by default: the hands are open then, a partial retreat is
    harmless, and the acceptance is about grasp + arc)."""

    arc_samples: int = 9
    tol_pos: float = 1e-3
    tol_rot: float = math.radians(0.5)
    max_iter: int = 50
    restarts: int = 1
    max_joint_jump: float = 0.6
    check_disengage: bool = False
    seed: dict[str, np.ndarray] = field(default_factory=lambda: {a: q.copy() for a, q in READY_POSTURE.items()})


@dataclass(frozen=True)
class _RimValve:
    """The valve as ``core.grasp_planner.plan_grasp_geometry`` reads it (its ``RimValve``): centre [m], R, radius
    [m]; plain fields, so that the planner's own checks and messages apply."""

    center: np.ndarray
    R: np.ndarray
    radius: float


def manipulation_task_targets(valve: ValveEstimate, rotation: float, arc_samples: int,
                              pregrasp_offset: float = 0.08,
                              disengage_retreat: float = 0.12) -> dict[str, list[HandPose]]:
    """The hand poses manipulation_node commands (``core.grasp_planner.plan_grasp_geometry``): pre-grasp,
    grasp, the grasp poses carried rigidly about the valve axis through ``rotation`` (``arc_samples`` poses,
    the last = release), then the disengage retreat of ``disengage_retreat`` [m] along -hand z."""
    from coman_valve_ros.core import grasp_planner as gp
    from coman_valve_ros.core.kinematics import axis_angle_matrix

    # The grasp variant manipulation_node tries first for this valve height (gp.height_grasp_variant).
    geo = gp.plan_grasp_geometry(_RimValve(valve.center, valve.rotation, valve.radius), rotation,
                                 pregrasp_offset, variant=gp.height_grasp_variant(float(valve.center[2])))
    axis = valve.rotation[:, 2]
    out: dict[str, list[HandPose]] = {}
    for arm in ARMS:
        p0, R0 = geo.grasp[arm]
        targets = [geo.pregrasp[arm], (p0, R0)]
        for s in np.linspace(0.0, 1.0, max(1, arc_samples) + 1)[1:]:
            rot = axis_angle_matrix(axis, float(s) * rotation)
            targets.append((valve.center + rot @ (p0 - valve.center), rot @ R0))
        p_end, R_end = targets[-1]
        targets.append((p_end - disengage_retreat * R_end[:, 2], R_end))
        out[arm] = targets
    return out


def core_task_targets(valve: ValveEstimate, rotation: float, arc_samples: int) -> dict[str, list[HandPose]]:
    """Hand targets from the control core's grasp planner (``core.grasp_planner.plan_grasps``): pre-grasp,
    grasp, ``arc_samples`` poses of its Rotate arc (the last = release), then disengage."""
    from coman_valve_ros.core import grasp_planner as gp

    plan = gp.plan_grasps(gp.ValveModel(valve.center, valve.rotation, valve.radius), rotation)
    out: dict[str, list[HandPose]] = {}
    for arm in ARMS:
        ap = plan.arm(arm)
        targets = [ap.pregrasp, ap.grasp]
        for t in np.linspace(0.0, plan.arc.duration, max(1, arc_samples) + 1)[1:]:
            p, R, _, _ = plan.arc.sample_arm(arm, float(t))
            targets.append((p, R))
        targets.append(ap.disengage)
        out[arm] = targets
    return out


TASK_TARGETS: dict[str, TaskTargets] = {
    'manipulation': manipulation_task_targets,
    'core': core_task_targets,
}


class IkStanceEvaluator:
    """:class:`~coman_valve_ros.walking.placement.StanceEvaluator` backed by the core kinematics and CLIK."""

    def __init__(self, kin: DualArmKinematics, clik: DualArmClik | None = None,
                 config: IkEvaluatorConfig | None = None, task_targets: TaskTargets | None = None) -> None:
        self.kin = kin
        self.clik = clik or DualArmClik(kin)
        self.config = config or IkEvaluatorConfig()
        self.task_targets = task_targets or manipulation_task_targets
        self.limits = {a: kin.joint_limits(a) for a in ARMS}
        # Cheap pre-filter: a target farther from the shoulder than the stretched arm is out of reach.
        self.shoulder: dict[str, np.ndarray] = {}
        self.reach: dict[str, float] = {}
        for arm in ARMS:
            chain = kin.chains[arm]
            self.shoulder[arm] = chain.pos0[0].copy()
            links = [float(np.linalg.norm(v)) for v in chain.pos0[1:]] + [float(np.linalg.norm(chain.hand_pos))]
            self.reach[arm] = sum(links) + 0.005

    def evaluate(self, valve: ValveEstimate, rotation_angle: float) -> CandidateEvaluation:
        return self.evaluate_batch([valve], rotation_angle)[0]

    def evaluate_batch(self, valves: Sequence[ValveEstimate], rotation_angle: float) -> list[CandidateEvaluation]:
        """Evaluate all ``valves`` (torso frame) for a turn of ``rotation_angle`` [rad] at once: the reach
        pre-check, then each arm's targets in order, solved for every candidate still alive in one batch."""
        if len(valves) == 0:
            return []
        cfg = self.config
        targets = [self.task_targets(v, rotation_angle, cfg.arc_samples) for v in valves]
        if not cfg.check_disengage:  # the last pose of every TaskTargets list is the disengage retreat
            targets = [{a: list(t[a])[:-1] for a in ARMS} for t in targets]
        batch = _Batch.empty(targets)
        self._check_reach(batch)
        for a_idx, arm in enumerate(ARMS):
            self._solve_arm(batch, a_idx, arm)
        return batch.evaluations(max(1, cfg.arc_samples))

    def _check_reach(self, batch: _Batch) -> None:
        """Cheap pre-check: a target farther from the shoulder than the stretched arm rules the candidate out."""
        for i, per_arm in enumerate(batch.targets):
            for arm in ARMS:
                far = [k for k, (p, _) in enumerate(per_arm[arm])
                       if np.linalg.norm(p - self.shoulder[arm]) > self.reach[arm]]
                if far and batch.feasible[i]:
                    batch.feasible[i] = False
                    batch.reasons[i] = (f'{arm} arm: target {far[0] + 1} beyond the stretched arm '
                                        f'({self.reach[arm]:.3f} m)')

    def _solve_arm(self, batch: _Batch, a_idx: int, arm: str) -> None:
        """Solve ``arm``'s targets in order, each warm-started from the previous solution of its candidate."""
        n = len(batch.targets)
        m = len(batch.targets[0][arm])
        q = np.broadcast_to(self.config.seed[arm], (n, 7)).copy()
        # The second arm is still solved where the first failed on the arc (partial arc share);
        # where the first could not even grasp the candidate is out.
        reached = batch.reached
        alive = batch.feasible.copy() if a_idx == 0 else (reached[:, 0] >= 2) & (batch.feasible | (reached[:, 0] > 2))
        for k in range(m):
            rows = np.nonzero(alive)[0]
            if rows.size == 0:
                break
            q_new, conv, pe, re = self._solve_target(batch, arm, k, q, rows)
            self._reject(batch, alive, arm, k, m, rows, q_new, q[rows], (conv, pe, re))
            ok = rows[alive[rows]]
            if ok.size == 0:
                continue
            q[ok] = q_new[np.isin(rows, ok)]
            self._record(batch, arm, a_idx, k, ok, q[ok])
        batch.feasible &= alive

    def _solve_target(self, batch: _Batch, arm: str, k: int, q: np.ndarray, rows: np.ndarray) -> tuple:
        """CLIK for target ``k`` of ``arm`` from ``q[rows]``; where the warm start is stuck (a CLIK local
        minimum), random restarts (on the arc the result must still pass the continuity check)."""
        cfg = self.config
        p_d = np.stack([batch.targets[i][arm][k][0] for i in rows])
        R_d = np.stack([batch.targets[i][arm][k][1] for i in rows])
        q_new, conv, pe, re, _ = self.clik.solve_batch(arm, q[rows], p_d, R_d, cfg.tol_pos, cfg.tol_rot,
                                                       cfg.max_iter, 0)
        if cfg.restarts > 0 and not np.all(conv):
            bad = np.nonzero(~conv)[0]
            q_r, c_r, pe_r, re_r, _ = self.clik.solve_batch(
                arm, q[rows[bad]], p_d[bad], R_d[bad], cfg.tol_pos, cfg.tol_rot, cfg.max_iter, cfg.restarts, seed=k)
            q_new[bad], conv[bad], pe[bad], re[bad] = q_r, c_r, pe_r, re_r
        return q_new, conv, pe, re

    def _reject(self, batch: _Batch, alive: np.ndarray, arm: str, k: int, m: int, rows: np.ndarray,
                q_new: np.ndarray, q_old: np.ndarray, solved: tuple) -> None:
        """Mark the candidates of ``rows`` whose target ``k`` was missed, or whose arm jumped on the arc, dead;
        the first reason of each candidate is kept."""
        conv, pe, re = solved
        cfg = self.config
        # Continuity along the arc only (pre-grasp, grasp and the disengage retreat are point-to-point).
        on_arc = k >= 2 and not (cfg.check_disengage and k == m - 1)
        jump = np.max(np.abs(q_new - q_old), axis=1) if on_arc else np.zeros(rows.size)
        for r, i in enumerate(rows):
            why = ''
            if not conv[r]:
                why = (f'{arm} arm: target {k + 1}/{m} ({_label(k, m)}) unreachable '
                       f'(err {pe[r] * 1000:.1f} mm, {math.degrees(re[r]):.1f} deg)')
            elif jump[r] > cfg.max_joint_jump:
                why = f'{arm} arm: joint jump {jump[r]:.2f} rad at {_label(k, m)} (arc not followed continuously)'
            if why:
                alive[i] = False
                if batch.feasible[i]:
                    batch.feasible[i] = False
                    batch.reasons[i] = why

    def _record(self, batch: _Batch, arm: str, a_idx: int, k: int, ok: np.ndarray, q_ok: np.ndarray) -> None:
        """Target ``k`` reached by the candidates ``ok`` with joints ``q_ok``: their metrics and solutions."""
        lo, hi = self.limits[arm]
        batch.reached[ok, a_idx] = k + 1
        _, _, J = self.kin.chains[arm].fk(q_ok)
        w = np.sqrt(np.maximum(np.linalg.det(J @ J.transpose(0, 2, 1)), 0.0))
        lim = np.min(np.minimum(q_ok - lo, hi - q_ok) / (hi - lo), axis=1)
        batch.manip[ok] = np.minimum(batch.manip[ok], w)
        batch.margin[ok] = np.minimum(batch.margin[ok], lim)
        for i, q_i in zip(ok, q_ok):
            batch.solutions[i][arm].append(q_i.copy())


@dataclass
class _Batch:
    """The candidates of one :meth:`IkStanceEvaluator.evaluate_batch` call as it proceeds.

    targets: per candidate, per arm, the ordered hand poses; feasible: no target missed yet; reasons: the first
    miss; reached (n, arms): task poses reached in order; margin, manip: smallest joint-limit margin [-] and
    manipulability so far; solutions: per candidate, per arm, the joint solutions [rad].
    """

    targets: list[Mapping[str, Sequence[HandPose]]]
    feasible: np.ndarray
    reasons: list[str]
    reached: np.ndarray
    margin: np.ndarray
    manip: np.ndarray
    solutions: list[dict[str, list[np.ndarray]]]

    @classmethod
    def empty(cls, targets: list[Mapping[str, Sequence[HandPose]]]) -> _Batch:
        n = len(targets)
        return cls(targets, np.ones(n, bool), [''] * n, np.full((n, len(ARMS)), 0, int), np.full(n, np.inf),
                   np.full(n, np.inf), [{a: [] for a in ARMS} for _ in range(n)])

    def evaluations(self, arc_samples: int) -> list[CandidateEvaluation]:
        """One :class:`CandidateEvaluation` per candidate; ``arc_samples`` [-] (at least 1) for the arc share."""
        out = []
        for i in range(len(self.targets)):
            if self.feasible[i]:
                sols = tuple(np.stack(self.solutions[i][a]) for a in ARMS)
                out.append(CandidateEvaluation(True, float(self.margin[i]), float(self.manip[i]),
                                               sum(len(s) for s in sols), '', sols, 1.0))
            else:
                # Arc samples both arms followed: after pre-grasp and grasp (2 poses), in order.
                arc_done = max(0, min(int(min(self.reached[i])) - 2, arc_samples))
                out.append(CandidateEvaluation(False, reason=self.reasons[i], arc_fraction=arc_done / arc_samples))
        return out


def _label(k: int, m: int) -> str:
    if k == 0:
        return 'pre-grasp'
    if k == 1:
        return 'grasp'
    return f'task pose {k + 1}/{m} (arc/release/disengage)'
