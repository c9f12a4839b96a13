"""Placement planning: where should the robot stand so that both hands can grasp and turn the valve?

Pure module (no rclpy). Build the problem with :func:`build_placement_problem` (the valve estimate in the torso
frame, the torso pose in the base frame, the rotation the task needs), then solve it with
:func:`plan_placement` and a :class:`StanceEvaluator` (the IK check, see ``walking/ik_evaluator.py``).

**Stance parametrisation** (valve-relative, so that a stance chosen once can be re-targeted from every fresh
valve estimate while walking): let ``c`` be the valve centre and ``a`` the horizontal unit vector along the valve
axis (pointing out of the face, toward the robot), both in the base plane. A stance ``(distance d [m],
lateral s [m], heading psi [rad])`` puts the base origin at ``c + d a + s l`` where ``l`` is the robot's left
when it faces the valve (``l = (a_y, -a_x)``), with heading ``atan2(-a_y, -a_x) + psi`` (psi = 0: facing the valve
squarely, psi > 0: turned counter-clockwise). When the valve axis is within ``vertical_axis_deg`` of vertical
(a valve lying flat) ``a`` falls back to the direction from the valve to the robot.

**Score** of a candidate: infeasible candidates (an IK target missed anywhere: pre-grasp, grasp or a sample of
the arc, either hand) are chosen only if no candidate is feasible and ``allow_partial`` is set, ranked by the
share of the rotation they allow (then :attr:`PlacementResult.feasible` is False); feasible ones score
``w_margin * margin / 0.5 + w_manip * min(1, manip / manip_ref) - w_offset * (|s| / s_max + |psi| / psi_max)``
with ``margin`` the smallest normalised joint-limit distance over every sample and joint (0..0.5) and
``manip`` the smallest Yoshikawa manipulability ``sqrt(det(J J^T))`` over every sample and both arms.

**Search**: ``coordinate`` (default): sweep the distance grid at (s, psi) = (0, 0), then the lateral grid, then
the heading grid at the best point, and repeat until nothing improves (cached, typically ~40 evaluations);
``grid``: every grid point (for benchmarks and checks). If the coordinate search finds nothing feasible it falls
back to the full grid (``exhaustive_fallback``; otherwise only when not even a partial stance was found).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from coman_valve_ros.walking.se2 import Pose2D


class PlacementError(RuntimeError):
    """No stance is feasible, or the input is unusable; ``data`` holds what was tried / why."""

    def __init__(self, message: str, **data: object) -> None:
        super().__init__(message + (f' {data!r}' if data else ''))
        self.data = data


class NoFeasibleStance(PlacementError):
    """The search found no stance from which the task is feasible (nor a partial one it may return)."""


@dataclass(frozen=True)
class ValveEstimate:
    """A valve: centre [m] (3,), rotation (3, 3) whose columns are its axes (z = rotation axis toward the
    robot), rim radius [m]; expressed in the frame the context says (torso unless noted)."""

    center: np.ndarray
    rotation: np.ndarray
    radius: float

    def transformed(self, T: np.ndarray) -> 'ValveEstimate':
        """This valve expressed in another frame: ``T`` (4, 4) maps this frame's coordinates to the other's."""
        return ValveEstimate(T[:3, :3] @ self.center + T[:3, 3], T[:3, :3] @ self.rotation, self.radius)

    def matrix(self) -> np.ndarray:
        """The pose as a 4x4 homogeneous matrix."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.center
        return T


@dataclass(frozen=True)
class StanceParams:
    """A stance relative to the valve: distance [m], lateral [m], heading [rad] (see the module docstring)."""

    distance: float
    lateral: float = 0.0
    heading: float = 0.0


@dataclass(frozen=True)
class CandidateEvaluation:
    """What the IK evaluator found for one stance.

    feasible: every target of both hands reached; joint_limit_margin [-]: smallest normalised distance to a
    joint limit over all samples (0 = at a limit, 0.5 = mid-range); manipulability [m^3-ish]: smallest
    sqrt(det(J J^T)) over samples and arms; samples [-]: IK targets solved; reason: why infeasible;
    arc_fraction [-]: share of the rotation both hands can follow from the grasp (1 when feasible; 0 when
    the grasp itself fails).
    """

    feasible: bool
    joint_limit_margin: float = 0.0
    manipulability: float = 0.0
    samples: int = 0
    reason: str = ''
    joint_solutions: tuple[np.ndarray, ...] = ()
    arc_fraction: float = 0.0


class StanceEvaluator(Protocol):
    """Checks a stance: can both hands do the whole task with the valve at ``valve`` (in the torso frame)?

    An evaluator may also offer ``evaluate_batch(valves, rotation_angle) -> list[CandidateEvaluation]``
    (vectorised over candidates); :func:`plan_placement` uses it for each sweep when present.
    """

    def evaluate(self, valve: ValveEstimate, rotation_angle: float) -> CandidateEvaluation:
        """``rotation_angle`` [rad] right-handed about the valve axis."""
        ...


@dataclass(frozen=True)
class PlacementConfig:
    """Search space and score weights.

    distance_min/max/step [m], lateral_max/step [m], heading_max/step [rad]: the candidate grid;
    nominal_distance [m]: where the coordinate search starts; w_margin, w_manip, w_offset [-], manip_ref:
    score weights/normaliser; search: 'coordinate' | 'grid'; max_rounds [-]: coordinate-search rounds;
    vertical_axis_deg [deg]: valve axes steeper than this use the bearing as approach direction;
    allow_partial: when no stance allows the whole rotation, return the one allowing the largest part of it
    (:attr:`PlacementResult.feasible` is then False) instead of raising; exhaustive_fallback: when the
    coordinate search finds no fully feasible stance, evaluate the whole grid (feasible stances can be isolated).
    """

    distance_min: float = 0.15
    distance_max: float = 0.60
    distance_step: float = 0.025
    lateral_max: float = 0.06
    lateral_step: float = 0.02
    heading_max: float = 0.2
    heading_step: float = 0.05
    nominal_distance: float = 0.32
    w_margin: float = 1.0
    w_manip: float = 0.5
    w_offset: float = 0.1
    manip_ref: float = 0.02
    search: str = 'coordinate'
    max_rounds: int = 3
    vertical_axis_deg: float = 75.0
    allow_partial: bool = True
    exhaustive_fallback: bool = True

    def grids(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The distance [m], lateral [m] and heading [rad] grids (symmetric ones include 0)."""
        def sym(limit: float, step: float) -> np.ndarray:
            n = int(math.floor(limit / step + 1e-9)) if step > 0 else 0
            return np.arange(-n, n + 1) * step
        if not (self.distance_step > 0 and self.distance_max >= self.distance_min):
            raise PlacementError('bad distance grid', min=self.distance_min, max=self.distance_max,
                                 step=self.distance_step)
        n_d = int(math.floor((self.distance_max - self.distance_min) / self.distance_step + 1e-9))
        return (self.distance_min + np.arange(n_d + 1) * self.distance_step,
                sym(self.lateral_max, self.lateral_step), sym(self.heading_max, self.heading_step))


@dataclass(frozen=True)
class PlacementProblem:
    """The built problem: valve in the current base frame, torso in base, the approach direction.

    valve_base: the valve in the base frame; T_base_torso (4, 4); rotation_angle [rad];
    approach (2,): unit vector in the base plane from the valve toward where the robot stands.
    """

    valve_base: ValveEstimate
    T_base_torso: np.ndarray
    rotation_angle: float
    approach: np.ndarray


@dataclass(frozen=True)
class ScoredCandidate:
    params: StanceParams
    stance: Pose2D
    evaluation: CandidateEvaluation
    score: float


@dataclass
class PlacementResult:
    """The chosen stance.

    params: valve-relative stance; displacement: the base's move from now, in the current base frame
    ([m, m, rad], a flatWalk goal); evaluation: its IK check; score [-]; valve_in_stance: the valve as it will be
    seen from the stance base frame (the planned relative pose); evaluated: candidates evaluated [-];
    feasible_count [-]; elapsed [s] wall time of the search.
    """

    params: StanceParams
    displacement: Pose2D
    evaluation: CandidateEvaluation
    score: float
    valve_in_stance: ValveEstimate
    evaluated: int
    feasible_count: int
    elapsed: float
    candidates: list[ScoredCandidate] = field(default_factory=list, repr=False)

    @property
    def feasible(self) -> bool:
        """The whole task (grasps and the whole arc, both hands) is IK-feasible from the stance."""
        return self.evaluation.feasible


def _check_valve(valve: ValveEstimate, what: str) -> None:
    c = np.asarray(valve.center, dtype=float)
    R = np.asarray(valve.rotation, dtype=float)
    if c.shape != (3,) or R.shape != (3, 3) or not (np.all(np.isfinite(c)) and np.all(np.isfinite(R))):
        raise PlacementError(f'{what}: centre/rotation must be finite (3,) and (3, 3)', center=c.tolist())
    if not (math.isfinite(valve.radius) and valve.radius > 0):
        raise PlacementError(f'{what}: radius must be finite and > 0', radius=valve.radius)
    if np.linalg.norm(R.T @ R - np.eye(3)) > 1e-3 or np.linalg.det(R) < 0:
        raise PlacementError(f'{what}: rotation is not a rotation matrix', rotation=R.round(4).tolist())


def build_placement_problem(valve_torso: ValveEstimate, T_base_torso: np.ndarray, rotation_angle: float,
                            config: PlacementConfig | None = None) -> PlacementProblem:
    """The problem from a (confirmed) valve estimate in torso, the torso pose in base (4, 4) and the turn [rad]."""
    config = config or PlacementConfig()
    _check_valve(valve_torso, 'valve estimate')
    T_base_torso = np.asarray(T_base_torso, dtype=float)
    if T_base_torso.shape != (4, 4) or not np.all(np.isfinite(T_base_torso)):
        raise PlacementError('T_base_torso must be a finite 4x4 matrix')
    if not math.isfinite(rotation_angle):
        raise PlacementError('rotation angle must be finite', rotation_angle=rotation_angle)
    valve_base = valve_torso.transformed(T_base_torso)
    axis = valve_base.rotation[:, 2]
    horizontal = float(np.hypot(axis[0], axis[1]))
    if horizontal > math.cos(math.radians(config.vertical_axis_deg)):
        approach = axis[:2] / horizontal
    else:
        bearing = -valve_base.center[:2]
        norm = float(np.linalg.norm(bearing))
        if norm < 1e-6:
            raise PlacementError('valve axis is vertical and the valve is above the base: no approach direction')
        approach = bearing / norm
    return PlacementProblem(valve_base, T_base_torso, float(rotation_angle), np.asarray(approach, dtype=float))


def stance_pose(problem: PlacementProblem, params: StanceParams) -> Pose2D:
    """The stance's base pose [m, m, rad] in the current base frame (= the flatWalk goal to walk there)."""
    a = problem.approach
    left = np.array([a[1], -a[0]])
    p = problem.valve_base.center[:2] + params.distance * a + params.lateral * left
    return Pose2D(float(p[0]), float(p[1]), math.atan2(-a[1], -a[0]) + params.heading)


def valve_in_stance_torso(problem: PlacementProblem, stance: Pose2D) -> ValveEstimate:
    """The valve in the torso frame of the robot standing at ``stance`` (same waist joints, same height)."""
    T = np.linalg.inv(problem.T_base_torso) @ np.linalg.inv(stance.as_matrix())
    return problem.valve_base.transformed(T)


def valve_in_stance_base(problem: PlacementProblem, stance: Pose2D) -> ValveEstimate:
    """The valve in the base frame of the robot standing at ``stance``."""
    return problem.valve_base.transformed(np.linalg.inv(stance.as_matrix()))


def score_candidate(evaluation: CandidateEvaluation, params: StanceParams, config: PlacementConfig) -> float:
    """The score of the module docstring; -inf when infeasible."""
    if not evaluation.feasible:
        # Partial stances rank below every feasible one (feasible scores are > -2 * w_offset), by arc share.
        if config.allow_partial and evaluation.arc_fraction > 0.0:
            return -10.0 + 5.0 * evaluation.arc_fraction
        return -math.inf
    offset = ((abs(params.lateral) / config.lateral_max if config.lateral_max > 0 else 0.0)
              + (abs(params.heading) / config.heading_max if config.heading_max > 0 else 0.0))
    return (config.w_margin * evaluation.joint_limit_margin / 0.5
            + config.w_manip * min(1.0, evaluation.manipulability / config.manip_ref)
            - config.w_offset * offset)


class _Candidates:
    """The evaluated candidates of one search, keyed by grid indices (distance, lateral, heading)."""

    def __init__(self, problem: PlacementProblem, evaluator: StanceEvaluator, config: PlacementConfig) -> None:
        self.problem = problem
        self.evaluator = evaluator
        self.config = config
        self.distances, self.laterals, self.headings = config.grids()
        self.cache: dict[tuple[int, int, int], ScoredCandidate] = {}
        self._batch = getattr(evaluator, 'evaluate_batch', None)

    def evaluate(self, keys: list[tuple[int, int, int]]) -> None:
        """Evaluate the grid points ``keys`` not evaluated yet (in one batch when the evaluator has one)."""
        todo = [k for k in dict.fromkeys(keys) if k not in self.cache]
        if not todo:
            return
        params = [StanceParams(float(self.distances[i]), float(self.laterals[j]), float(self.headings[k]))
                  for i, j, k in todo]
        stances = [stance_pose(self.problem, p) for p in params]
        valves = [valve_in_stance_torso(self.problem, s) for s in stances]
        rotation = self.problem.rotation_angle
        if self._batch is not None:
            evaluations = self._batch(valves, rotation)
        else:
            evaluations = [self.evaluator.evaluate(v, rotation) for v in valves]
        for key, p, s, e in zip(todo, params, stances, evaluations):
            self.cache[key] = ScoredCandidate(p, s, e, score_candidate(e, p, self.config))

    def full_grid(self) -> None:
        self.evaluate([(i, j, k) for i in range(len(self.distances)) for j in range(len(self.laterals))
                       for k in range(len(self.headings))])

    def best_key(self) -> tuple[int, int, int]:
        return max(((key, c) for key, c in self.cache.items()), key=lambda kc: kc[1].score)[0]

    def coordinate_search(self) -> None:
        """Sweep each axis through the best point so far, round after round, until nothing improves; fall back
        to the full grid when no candidate is feasible (see the module docstring)."""
        config = self.config
        best = (int(np.argmin(np.abs(self.distances - config.nominal_distance))),
                int(np.argmin(np.abs(self.laterals))), int(np.argmin(np.abs(self.headings))))
        for _ in range(max(1, config.max_rounds)):
            previous = best
            for axis, grid in enumerate((self.distances, self.laterals, self.headings)):
                keys = []
                for index in range(len(grid)):
                    key = list(best)
                    key[axis] = index
                    keys.append(tuple(key))
                self.evaluate(keys)
                best = self.best_key()
            if best == previous:
                break
        candidates = self.cache.values()
        if not any(c.evaluation.feasible for c in candidates) and (
                config.exhaustive_fallback or not any(c.score > -math.inf for c in candidates)):
            self.full_grid()


def _no_feasible_stance(ranked: list[ScoredCandidate]) -> NoFeasibleStance:
    """The error, with the reasons summarised by kind (text before the first '(' holds no numbers), most
    frequent first."""
    counts: dict[str, int] = {}
    for c in ranked:
        kind = c.evaluation.reason.split('(')[0].strip()
        counts[kind] = counts.get(kind, 0) + 1
    reasons = dict(sorted(counts.items(), key=lambda kv: -kv[1])[:5])
    return NoFeasibleStance('no feasible stance in the search grid', evaluated=len(ranked), reasons=reasons)


def plan_placement(problem: PlacementProblem, evaluator: StanceEvaluator,
                   config: PlacementConfig | None = None) -> PlacementResult:
    """Search the stance grid (see the module docstring); raises :class:`NoFeasibleStance` if none is
    feasible (and no partial one may be returned), :class:`PlacementError` on a bad configuration."""
    config = config or PlacementConfig()
    if config.search not in ('coordinate', 'grid'):
        raise PlacementError('unknown search', search=config.search)
    started = time.perf_counter()
    candidates = _Candidates(problem, evaluator, config)
    if config.search == 'grid':
        candidates.full_grid()
    else:
        candidates.coordinate_search()
    ranked = sorted(candidates.cache.values(), key=lambda c: c.score, reverse=True)
    feasible = [c for c in ranked if c.evaluation.feasible]
    if feasible:
        chosen = feasible[0]
    elif config.allow_partial and ranked and ranked[0].score > -math.inf:
        chosen = ranked[0]
    else:
        raise _no_feasible_stance(ranked)
    return PlacementResult(chosen.params, chosen.stance, chosen.evaluation, chosen.score,
                           valve_in_stance_base(problem, chosen.stance), len(ranked), len(feasible),
                           time.perf_counter() - started, ranked)


@dataclass(frozen=True)
class StanceError:
    """How far the robot is from a planned stance, from the valve as seen now (base frame).

    position [m]: |valve centre now - planned valve centre| in the base plane; heading [rad]: valve axis
    heading now minus planned (wrapped); displacement: the flatWalk goal that would close the gap.
    """

    position: float
    heading: float
    displacement: Pose2D


def stance_error(problem_now: PlacementProblem, params: StanceParams) -> StanceError:
    """Error of the current base pose w.r.t. the stance ``params``, with the valve estimated now."""
    displacement = stance_pose(problem_now, params)
    valve_now = problem_now.valve_base
    planned = valve_in_stance_base(problem_now, displacement)  # what the valve will look like from there
    delta = planned.center[:2] - valve_now.center[:2]
    # Planned heading of the valve axis seen from the stance: pi - psi; now: its heading in the base frame.
    heading_now = math.atan2(problem_now.approach[1], problem_now.approach[0])
    heading_err = math.remainder(heading_now - (math.pi - params.heading), 2 * math.pi)
    return StanceError(float(np.linalg.norm(delta)), heading_err, displacement)
