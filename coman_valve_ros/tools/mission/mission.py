"""One mission, step by step, as a pilot would fly it through the nodes' public topics, services and actions.

:class:`Mission` has one method per phase: :meth:`~Mission.reset` the world, :meth:`~Mission.search` for the
valve (turning in place until perception confirms it), :meth:`~Mission.approach` a stance (ApproachValve, asking
for less turn per cycle while no stance allows it), :meth:`~Mission.cycle` through Reach - Grasp - Rotate -
Release - Disengage (paper Fig. 6) until the valve has turned by the target angle, and :meth:`~Mission.recover`
when every grasp of a cycle failed (back off, approach anew). ``runner.run_mission`` sets up the nodes around it,
records, plots and writes the summary.
"""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from enum import Enum
from typing import Any

from coman_valve_ros import names
from coman_valve_ros.interfaces import ApproachOutcome, ManipulationCommandWord
from coman_valve_ros.manipulation.state_machine import STABLE_STATES, State
from coman_valve_ros.tools.mission.config import ANGLE_TOLERANCE_DEG, MissionFailed, MissionResult, ScenarioConfig
from coman_valve_ros.tools.mission.launcher import RECORDER_NODE
from coman_valve_ros.tools.mission.observer import Observer
from coman_valve_ros.tools.pilot import TaskResult, walk_result

#: manipulation_node's stable state -> the primitive a pilot sends next (paper Fig. 6).
NEXT_PRIMITIVE = {State.IDLE: ManipulationCommandWord.REACH, State.DISENGAGED: ManipulationCommandWord.REACH,
                  State.REACHED: ManipulationCommandWord.GRASP, State.GRASPED: ManipulationCommandWord.ROTATE,
                  State.ROTATED: ManipulationCommandWord.RELEASE, State.RELEASED: ManipulationCommandWord.DISENGAGE}
#: Headings [deg] relative to the start, looked from in turn while perception has not confirmed the valve.
SEARCH_HEADINGS_DEG = (0.0, 20.0, -20.0, 40.0, -40.0, 60.0, -60.0)
#: flatWalk limits one rotate to 0.8 rad: the search turns this much at most per command [deg]
SEARCH_TURN_MAX_DEG = 40.0
#: the smallest turn a cycle asks for: the last cycle turns what is left, but at least this [deg]
MIN_CYCLE_TURN_DEG = 5.0
#: the module's turn counts as the target when within this of it [deg]
TARGET_SLACK_DEG = 0.5
REACH, GRASP, ROTATE, RELEASE, DISENGAGE = (word.value for word in ManipulationCommandWord)


class ProgressPrinter:
    """The mission's progress: on a terminal one live line, redrawn at most ``period`` [s wall] apart; into a
    file or a pipe one line per phase change (``make demo > log`` wrote thousands of ``\\r``-joined copies)."""

    def __init__(self, stream: Any, period: float = 0.1) -> None:
        self.stream = stream
        self.live = bool(getattr(stream, 'isatty', lambda: False)())
        self.period = period
        self._phase: str | None = None
        self._shown = -math.inf

    def show(self, line: str, phase: str) -> None:
        """``line``: the full status; ``phase``: what must change for a new line in a file."""
        if self.live:
            now = time.monotonic()
            if phase != self._phase or now - self._shown >= self.period:
                self._phase, self._shown = phase, now
                self.stream.write('\r' + line)
                self.stream.flush()
        elif phase != self._phase:
            self._phase = phase
            self.stream.write(line.rstrip() + '\n')
            self.stream.flush()


def back_off_arms_after_failed_grasps(pilot: Any, step_timeout: float, progress: Any, where: str = '') -> Any:
    """From reached / released after failed grasps: open the hands in place first (manipulation_node refuses to
    move the arms away while an interrupted Grasp may have left the fingers closed on the rim, and refuses
    'release' when none was), then disengage. ``pilot``: a :class:`~coman_valve_ros.tools.pilot.Pilot`;
    ``progress(primitive)`` is called while waiting. Returns the manipulation state after it (None: no answer);
    raises :class:`MissionFailed` when disengage is refused."""
    if pilot.command(RELEASE, 0.0).accepted:
        pilot.wait_for_state(STABLE_STATES, step_timeout, progress=lambda: progress(RELEASE))
    state = pilot.node.manipulation_state
    if state is None or state.state not in (State.REACHED, State.RELEASED):
        return state
    outcome = pilot.command(DISENGAGE, 0.0)
    if not outcome.accepted:
        raise MissionFailed(f'{where}disengage refused: {outcome.describe()}')
    return pilot.wait_for_state(STABLE_STATES, step_timeout, progress=lambda: progress(DISENGAGE))


class _Grasp(Enum):
    """What the cycle does at a Grasp, given the attempts made (:meth:`Mission._before_grasp`)."""

    SEND = 'send'               # grasp (again)
    REAPPROACHED = 'again'      # every grasp failed: a new stance was approached; go on from its state
    STOP = 'stop'               # every grasp failed, but the valve is within the tolerance already


class Mission:
    """A pilot's mission over :class:`~coman_valve_ros.tools.pilot.Pilot`: the phases in :meth:`run`'s order.

    ``check_alive()`` raises :class:`MissionFailed` when a node died or the mission's time is up; every progress
    report calls it (the pilot's waits call it too, as its ``watch``). Ground truth (``observer``) is read only
    to report how far the valve really turned.
    """

    def __init__(self, config: ScenarioConfig, pilot: Any, observer: Observer, result: MissionResult,
                 check_alive: Callable[[], None]) -> None:
        self.config = config
        self.pilot = pilot
        self.node = pilot.node
        self.observer = observer
        self.result = result
        self.check_alive = check_alive
        self.printer = ProgressPrinter(sys.stdout)
        self.angle0 = 0.0               # ground-truth valve angle after the reset [rad]
        self.rotate_step = config.rotate_step   # turn per cycle the first approach found a stance for [deg]
        self._attempts: list[dict[str, Any]] = []
        # the cycle's bookkeeping (see cycle())
        self._turned0 = self._commanded0 = 0.0
        self._step = self.rotate_step
        self._grasp_attempts = 0
        self._last_grasp_failure = ''   # a fault acknowledged later clears the state's reason: kept for the report
        #: called with a phase name at the stance ('approached'), half-way through the first Rotate ('rotating')
        #: and at the end ('done'): --screenshots takes a picture of the console there
        self.snapshot: Callable[[str], None] = lambda phase: None

    def run(self) -> None:
        """The whole mission; raises :class:`MissionFailed` where it stops."""
        if self.config.record:
            self.wait_for_recorder()
        self.reset()
        self.result.search_turns_deg = self.search()
        self.rotate_step = self.approach(self.config.rotate_step)
        self.snapshot('approached')
        self.start_manipulation()
        self.cycle()
        self.snapshot('done')
        if self.config.progress and self.printer.live:
            print()         # end the live line

    # --- reports ---------------------------------------------------------------------------------
    def progress(self, text: str = '') -> None:
        """Check the nodes and the time, then show the progress line (``text``: what is going on)."""
        self.check_alive()
        state = self.node.manipulation_state
        if state is not None and state.state == State.ROTATING and \
                state.rotate_progress >= 0.5 * state.rotate_angle > 0:
            self.snapshot('rotating')
        if not self.config.progress:
            return
        angle = self.observer.valve_angle
        phase = f'{state.state if state else "-":<12} cycle {self.result.cycles + 1}'
        k_x_d = self.observer.k_x_d[-1] if self.observer.k_x_d else float('nan')
        self.printer.show(f'[{self.observer.sim_time:7.1f} s sim] {phase} valve '
                          f'{math.degrees(angle) if angle is not None else float("nan"):7.1f} / '
                          f'{self.config.target_angle:.0f} deg  k_x_d {k_x_d:6.1f} N/m {text:<30}',
                          phase=f'{phase} {text}')

    def turned(self) -> float:
        """Ground truth, for the report only [deg]."""
        return math.degrees((self.observer.valve_angle or self.angle0) - self.angle0)

    def module_turned(self) -> float:
        """What the module reports turned, measured by its hands on the rim [deg] (updated at each Release):
        what a pilot sees, so what decides how many cycles are still needed."""
        state = self.node.manipulation_state
        return math.degrees(state.angle_turned_measured) if state is not None else 0.0

    def commanded(self) -> float:
        """The module's Rotates completed, as commanded [deg] (reported beside the measured turn)."""
        state = self.node.manipulation_state
        return math.degrees(state.angle_turned) if state is not None else 0.0

    def _where(self) -> str:
        return f'cycle {self.result.cycles + 1}'

    # --- 0. the recording, 1. the world -------------------------------------------------------------
    def wait_for_recorder(self) -> None:
        """Every run is recorded from its start. The recorder is started first but at a lower priority, and under
        load its first graph poll came after walking_node had died in a kill test (no walking state in the bag):
        wait until it subscribes to each robot node's state topic."""
        topics = (names.JOINT_STATES, names.WALK_STATE, names.MANIPULATION_STATE, names.IMPEDANCE_FAULT,
                  names.VALVE_DATA)

        def unrecorded() -> list[str]:
            return [t for t in topics if not any(i.node_name == RECORDER_NODE[0]
                                                 for i in self.node.get_subscriptions_info_by_topic(t))]
        if not self.pilot.spin_until(lambda: not unrecorded(), 60.0):
            raise MissionFailed(f'the recorder did not subscribe to {unrecorded()} within 60 s: the run would not '
                                'be recorded from its start')

    def reset(self) -> None:
        """ResetWorld with the mission's valve and start pose; remembers the valve's ground-truth angle."""
        from coman_valve_msgs.srv import ResetWorld

        reset = self.node.create_client(ResetWorld, names.SIM_RESET)
        if not self.pilot.spin_until(reset.service_is_ready, 60.0):
            raise MissionFailed('sim_node did not offer ' + names.SIM_RESET)
        future = reset.call_async(self.config.world_request())
        if not self.pilot.spin_until(future.done, 60.0) or not future.result().success:
            raise MissionFailed(f'world reset failed: {future.result().message if future.done() else "no answer"}')
        self.pilot.spin_until(lambda: self.observer.valve_angle is not None, 10.0)
        self.angle0 = self.observer.valve_angle or 0.0

    # --- 2. the search -----------------------------------------------------------------------------
    def search(self) -> list[float]:
        """Perception must confirm the valve. The robot does not face it (the camera sees +-29 deg): like a pilot,
        look around by turning in place through :data:`SEARCH_HEADINGS_DEG` while it is not confirmed; returns
        the turns made [deg]."""
        turns: list[float] = []
        heading = 0.0
        for target in SEARCH_HEADINGS_DEG:
            while abs(target - heading) > 1e-6:
                turn = max(-SEARCH_TURN_MAX_DEG, min(SEARCH_TURN_MAX_DEG, target - heading))
                self.progress(f'looking for the valve: turning {turn:+.0f} deg')
                state = self.pilot.walk(0.0, 0.0, math.radians(turn), timeout_sec=60.0)
                if walk_result(state) is not TaskResult.SUCCEEDED:
                    raise MissionFailed(f'valve search: turn of {turn:+.0f} deg not done '
                                        f'({state.state + ": " + state.reason if state else "no answer"})')
                heading += turn
                turns.append(turn)
            if self._valve_confirmed_from_here():
                return turns
        raise MissionFailed(f'perception did not confirm a valve from headings {list(SEARCH_HEADINGS_DEG)} deg')

    def _valve_confirmed_from_here(self) -> bool:
        """Does perception confirm the valve in an estimate taken from now on? 3 consistent detections at 10 Hz
        are needed; 4 s of sim time leave room for a slow first frame."""
        t_look = self.observer.sim_time

        def confirmed() -> bool:
            valve = self.node.valve
            return valve is not None and valve.confirmed and \
                valve.header.stamp.sec + valve.header.stamp.nanosec * 1e-9 >= t_look

        return self.pilot.spin_until(lambda: (self.progress('waiting for the valve') or True) and (
            confirmed() or self.observer.sim_time > t_look + 4.0), 120.0) and confirmed()

    # --- 3. the approach ---------------------------------------------------------------------------
    def approach(self, rotate_step: float) -> float:
        """Walk to a stance from which the turn is feasible (ApproachValve). The arms' wrist limits make large
        turns feasible only for some valve poses: like a pilot, ask for half the turn per cycle while no stance
        allows it (down to min_rotate_step). Returns the turn per cycle a stance was found for [deg]."""
        while True:
            self.progress(f'approaching for {rotate_step:.0f} deg turns')
            answer = self.pilot.approach_valve(math.radians(rotate_step), timeout_sec=self.config.step_timeout * 2,
                                               feedback=lambda fb: self.progress(f'approach: {fb.feedback.phase}'))
            if answer is None:
                raise MissionFailed('approach_valve: no answer from walking_node')
            self._attempts.append({'rotate_step_deg': rotate_step, 'success': answer.success,
                                   'message': answer.message, 'steps': answer.steps_taken,
                                   'position_error_m': answer.stance_error_position,
                                   'heading_error_rad': answer.stance_error_heading})
            self.result.approach = {'attempts': self._attempts}
            if answer.success:
                self.result.approach['rotate_step_deg'] = rotate_step
                return rotate_step
            if answer.outcome != ApproachOutcome.INFEASIBLE or rotate_step / 2 < self.config.min_rotate_step:
                raise MissionFailed(f'approach_valve failed: {answer.message}')
            rotate_step /= 2

    def camera_rate(self, rate: float) -> None:
        """The sim camera's rate [Hz] (frames cost the loop; only the search and approach need many)."""
        if self.config.camera_rate_manipulating > 0.0:
            why = self.pilot.set_parameters('sim_node', {'camera_rate': float(rate)})
            if why:     # a slower mission, not a failed one
                print(f'\nscenario: camera rate not changed to {rate:g} Hz: {why}', file=sys.stderr, flush=True)

    def wait_for_valve_data(self, after: float) -> None:
        """At the stance the valve is below the camera's view; walking_node hands over the last confirmed
        estimate carried by odometry. Wait until manipulation_node holds valve data (and 1 s of sim time after
        ``after`` [s sim], so a re-approach's new estimate has replaced the old one)."""
        def holds_valve_data() -> bool:
            self.progress('waiting for valve data')
            state = self.node.manipulation_state
            return state is not None and state.valve_data_valid and self.observer.sim_time >= after + 1.0

        if not self.pilot.spin_until(holds_valve_data, 30.0):
            raise MissionFailed('manipulation_node holds no valve data at the stance')

    def start_manipulation(self) -> None:
        """Switch the module on at the stance, once it holds valve data; the camera slows down."""
        outcome = self.pilot.switch('start', 10.0)
        if not outcome.accepted:
            raise MissionFailed('switch start: ' + outcome.describe())
        self.wait_for_valve_data(self.observer.sim_time - 1.0)
        self.camera_rate(self.config.camera_rate_manipulating)

    # --- 4. the cycles of Fig. 6 ---------------------------------------------------------------------
    def cycle(self) -> None:
        """A pilot's loop over Fig. 6: send the primitive that follows the module's stable state until the module
        measured the target turned. A primitive that could not finish returns the module to the state it was
        commanded from (a grasp blocked by a spoke ends back in 'reached': retried, the module has learnt where
        the spoke is); a safety fault is acknowledged with 'start' and the cycle goes on from where it stopped (a
        partial turn counts), a few times per mission."""
        self._turned0, self._commanded0 = self.module_turned(), self.commanded()
        self._step = self.rotate_step
        self._grasp_attempts = 0
        self._last_grasp_failure = ''
        while self._turned_so_far() < self.config.target_angle - TARGET_SLACK_DEG:
            if not self._cycle_step():
                break
        self._finish_cycle()
        self._report_turn()
        self.result.angle_turned_deg = self.turned()

    def _shortfall(self) -> float:
        """[deg] per completed Rotate of this mission, how much less the hands measured turned than commanded
        (0 before the first, never negative)."""
        rotates = self.result.cycles
        if rotates <= 0:
            return 0.0
        return max(0.0, ((self.commanded() - self._commanded0) - self._turned_so_far()) / rotates)

    def _turned_so_far(self) -> float:
        """[deg] the module measured turned in this mission."""
        return self.module_turned() - self._turned0

    def _report_turn(self) -> None:
        self.result.angle_commanded_deg = self.commanded() - self._commanded0
        self.result.angle_measured_deg = self._turned_so_far()

    def _cycle_step(self) -> bool:
        """Send one primitive and take its end; False: stop turning (the valve is within the tolerance)."""
        state = self.node.manipulation_state
        current = state.state if state is not None else ''
        if current not in NEXT_PRIMITIVE:
            raise MissionFailed(f'{self._where()}: manipulation_node in unexpected state {current!r}')
        primitive = NEXT_PRIMITIVE[current].value
        if primitive == REACH:
            remaining = self.config.target_angle - self._turned_so_far()
            # The last cycle: what is left, plus what each Rotate so far fell short of its arc by (the compliant
            # hands end e_x behind the arc, about 3 deg at 2 Nm): a 5 deg top-up would otherwise turn 2.
            self._step = min(self.rotate_step, max(remaining + self._shortfall(), MIN_CYCLE_TURN_DEG))
            self._grasp_attempts = 0
        if primitive == GRASP:
            decision = self._before_grasp(state)
            if decision is not _Grasp.SEND:
                return decision is _Grasp.REAPPROACHED
        self._primitive_ended(primitive, self._send(primitive))
        return True

    def _before_grasp(self, state: Any) -> _Grasp:
        """Count the grasp attempts; after grasp_retries failed retries, recover (or stop near the target)."""
        self._grasp_attempts += 1
        if self._grasp_attempts > 1:
            self.result.grasp_retries += 1
        if self._grasp_attempts <= self.config.grasp_retries + 1:
            return _Grasp.SEND
        if self._turned_so_far() >= self.config.target_angle - ANGLE_TOLERANCE_DEG:
            # Only a top-up was left and the valve is within the tolerance already: back off, stop.
            self.result.faults.append(f'{self._where()}: top-up grasp failed, stopped within '
                                      f'{ANGLE_TOLERANCE_DEG:g} deg of the target: {state.reason}')
            self.back_off_arms()
            return _Grasp.STOP
        why = (f'no grasp after {self._grasp_attempts - 1} attempts: '
               f'{self._last_grasp_failure or (state.reason if state else "")}')
        if len(self.result.reapproaches) < self.config.max_reapproaches:
            self.recover(why)
            self._grasp_attempts, self._last_grasp_failure = 0, ''
            return _Grasp.REAPPROACHED
        raise MissionFailed(f'{self._where()}: {why}')

    def _send(self, primitive: str) -> Any:
        """Command ``primitive`` and wait for the stable state it ends in; returns that state."""
        # Reach plans the grasp for the coming turn, so it gets the angle too. (After a fault in Rotate the
        # module resumes in 'rotated' when the valve had turned, 'grasped' when not: the cycle goes on.)
        angle = math.radians(self._step) if primitive in (REACH, ROTATE) else 0.0
        outcome = self.pilot.command(primitive, angle)
        if outcome.accepted is False and outcome.state == State.FAULT:
            # A safety stop that came between reading the state and sending (the planner's fault is
            # asynchronous): the same recovery as a fault that ends a primitive.
            state = self.node.manipulation_state
        elif not outcome.accepted:
            raise MissionFailed(f'{self._where()}: {outcome.describe()}')
        else:
            state = self.pilot.wait_for_state(STABLE_STATES, self.config.step_timeout,
                                              progress=lambda: self.progress(primitive))
        if state is None:
            raise MissionFailed(f'{self._where()}: {primitive} did not finish within '
                                f'{self.config.step_timeout:.0f} s')
        return state

    def _primitive_ended(self, primitive: str, state: Any) -> None:
        """Take the state ``primitive`` ended in: a stop fails the mission, a fault is recovered from, a
        disengage completes a cycle."""
        if state.state == State.DISABLED:
            raise MissionFailed(f'{self._where()}: manipulation_node was stopped during {primitive}')
        if primitive == GRASP and state.state != State.GRASPED and state.reason:
            self._last_grasp_failure = state.reason
        if state.state == State.FAULT:
            self.result.faults.append(f'{self._where()}, {primitive}: {state.reason}')
            if len(self.result.faults) > self.config.max_faults:
                raise MissionFailed(f'{self._where()}: {primitive} ended in fault: {state.reason} '
                                    f'({len(self.result.faults)} faults)')
            self.acknowledge_fault()
            return
        if primitive == DISENGAGE and state.state == State.DISENGAGED:
            self.result.cycles += 1
            self.result.angle_turned_deg = self.turned()
            self._report_turn()
        if self.result.cycles > 3 * math.ceil(self.config.target_angle / self.rotate_step) + 2:
            raise MissionFailed(f'the valve turned only {self.turned():.1f} deg in {self.result.cycles} cycles')

    def _finish_cycle(self) -> None:
        """The module's count is complete once the hands let go: finish the cycle like a pilot would."""
        state = self.node.manipulation_state
        for primitive in (RELEASE, DISENGAGE):
            if state is not None and NEXT_PRIMITIVE.get(state.state) == primitive:
                if self.pilot.command(primitive, 0.0).accepted:
                    state = self.pilot.wait_for_state(STABLE_STATES, self.config.step_timeout,
                                                      progress=lambda primitive=primitive: self.progress(primitive))
                if state is not None and state.state == State.DISENGAGED:
                    self.result.cycles += 1

    # --- recovery ---------------------------------------------------------------------------------
    def acknowledge_fault(self, where: str = '') -> None:
        """'start' acknowledges a safety fault; wait until the module is back in a stable state."""
        ack = self.pilot.switch('start', 10.0)
        if not ack.accepted:
            raise MissionFailed(f'{self._where()}: {where}fault not acknowledged: {ack.describe()}')
        self.pilot.spin_until(lambda: self.node.manipulation_state is not None
                              and self.node.manipulation_state.state in STABLE_STATES, 10.0)

    def back_off_arms(self) -> Any:
        """:func:`back_off_arms_after_failed_grasps` for this mission."""
        return back_off_arms_after_failed_grasps(self.pilot, self.config.step_timeout, self.progress,
                                                 f'{self._where()}: ')

    def recover(self, why: str) -> None:
        """A pilot's recovery when every grasp of a cycle failed (the hands close on air or meet spokes: the
        estimate carried to the stance or the stance itself is off): back the arms off, walk back until the
        camera sees the valve, approach anew (fresh estimates, a new stance), then go on with the cycle."""
        self.result.reapproaches.append(f'{self._where()}: {why}')
        state = self.node.manipulation_state
        if state is not None and state.state == State.FAULT:       # the last grasp ended in a safety stop
            self.result.faults.append(f'{self._where()}, grasp: {state.reason}')
            self.acknowledge_fault('re-approach: ')
            state = self.node.manipulation_state
        if state is not None and state.state in (State.REACHED, State.RELEASED):
            state = self.back_off_arms()
        if state is None or state.state not in (State.DISENGAGED, State.IDLE):
            raise MissionFailed(f'{self._where()}: re-approach: arms not disengaged '
                                f'({state.state if state else "no state"})')
        self.camera_rate(10.0)
        self.progress('re-approach: backing off')
        walked = self.pilot.walk(-self.config.reapproach_backoff, 0.0, 0.0, timeout_sec=60.0)
        if walk_result(walked) is not TaskResult.SUCCEEDED:
            raise MissionFailed(f'{self._where()}: re-approach: backing off not done '
                                f'({walked.state + ": " + walked.reason if walked else "no answer"})')
        # (the turn per cycle stays the one of the first approach; this approach's is in the summary)
        self.approach(self.rotate_step)
        self.wait_for_valve_data(self.observer.sim_time)
        self.camera_rate(self.config.camera_rate_manipulating)
