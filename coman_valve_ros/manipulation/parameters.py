"""manipulation_node's parameters: the spec of each one and the rules between them (pure, no rclpy).

The motion parameters configure :class:`~coman_valve_ros.manipulation.motion.MotionConfig` and take their
defaults from it; the others belong to the node. rclpy enforces type, range and read-only from the spec; the
rules that involve two parameters, or the state of the module, are the functions below.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from coman_valve_ros.manipulation.motion import MotionConfig
from coman_valve_ros.params import ParamSpec, array_problem, from_field


def _motion(field: str, description: str, unit: str, low: float, high: float) -> ParamSpec:
    return from_field(MotionConfig, field, description, unit, range=(low, high))


PARAMETERS: tuple[ParamSpec, ...] = (
    # read only: the tick period is fixed
    ParamSpec('control_rate', 200.0, 'ArmTargets streaming rate, ticked by joint_states stamps (at most their rate)',
              'Hz', (10.0, 2000.0), read_only=True),
    ParamSpec('default_rotate_angle', math.pi / 2, 'Rotate angle when the command gives 0', 'rad',
              (-math.pi, math.pi)),
    ParamSpec('max_rotate_angle', math.pi, 'bound on |angle| of one Rotate', 'rad', (0.05, 2 * math.pi)),
    _motion('reach_speed', 'mean Cartesian hand speed of Reach/Disengage quintics', 'm/s', 0.01, 1.0),
    _motion('reach_min_duration', 'shortest Reach/Disengage', 's', 0.1, 30.0),
    _motion('pregrasp_offset', 'pre-grasp distance of the hands from the rim along the approach', 'm', 0.0, 0.3),
    _motion('approach_duration', 'Grasp: approach from pre-grasp to grasp pose', 's', 0.1, 30.0),
    _motion('close_duration', 'Grasp: SoftHand closing ramp', 's', 0.05, 10.0),
    _motion('grasp_settle', 'Grasp: wait after closing before grasped', 's', 0.0, 10.0),
    _motion('grasp_closure', 'SoftHand synergy set-point when grasping', '0..1', 0.0, 1.0),
    ParamSpec('grip_force', 0.0, 'SoftHand grip force bound; <= 0 = simulator default', 'N', (-1.0, 500.0)),
    _motion('rotate_speed', 'mean valve angular speed of Rotate', 'rad/s', 0.01, 3.0),
    _motion('rotate_settle', 'Rotate: hold at the arc end before rotated (Eq. (6) keeps adapting)', 's', 0.0, 10.0),
    _motion('open_duration', 'Release: SoftHand opening ramp', 's', 0.05, 10.0),
    _motion('release_settle', 'Release: wait after opening', 's', 0.0, 10.0),
    _motion('disengage_retreat', 'Disengage: retreat from the rim along -approach', 'm', 0.0, 0.5),
    _motion('clik_gain', 'CLIK task-error gain (x the control period < 1)', '1/s', 0.1, 500.0),
    _motion('arc_centering', "grasp points moved back by this fraction of the planned rotation (0.5 = arc centred "
            "on 3/9 o'clock, 0 = start there)", '-', -1.0, 1.0),
    from_field(MotionConfig, 'adapt_grasp_to_height', 'grasp valves above/below the torso height lower/higher on '
               'the rim, hands turned about the rim tangent (core.grasp_planner.height_grasp_variant, what '
               "walking_node plans stances for); false = always at 9/3 o'clock"),
    _motion('approach_closure', 'SoftHand pre-shape during Reach and the Grasp approach', '0..1', 0.0, 0.55),
    _motion('reach_standoff', 'Reach passes this far behind the pre-grasp pose first', 'm', 0.0, 0.3),
    _motion('grasp_squeeze', 'approach end beyond the rim centre line along hand z (< 0: stop short, the closing '
            'fingers pull the hand on)', 'm', -0.02, 0.02),
    _motion('grasp_pitch', 'hand tilt about its y axis at the grasp (+left/-right) to centre the wrist pitch range '
            'on the Rotate arc', 'rad', -0.5, 0.5),
    _motion('null_gain', 'CLIK Chan & Dubey joint-limit gradient gain', 'rad^2/s', 0.0, 50.0),
    _motion('posture_gain', 'Rotate: CLIK null-space pull towards the arm posture that best realizes '
            'posture_stiffness (0 = off)', '1/s', 0.0, 20.0),
    from_field(MotionConfig, 'posture_stiffness', 'the hand-frame stiffness diagonal the Rotate posture is chosen '
               'for', 'N/m x3, Nm/rad x3'),
    _motion('approach_contact_force', 'Grasp approach: a wrist force change along hand y/z above this = blocked '
            '(e.g. a finger on a spoke): re-grasp further along the rim', 'N', 0.5, 100.0),
    _motion('regrasp_shift', 'how far along the rim a re-grasp moves the grasp points', 'rad', 0.05, 1.5),
    from_field(MotionConfig, 'max_regrasps', 're-grasps before Grasp gives up', range=(0, 10)),
    _motion('spoke_clearance', 'grasp points keep this angle from every spoke felt so far (spoke memory, advanced '
            'by the measured turn)', 'rad', 0.0, 1.5),
    _motion('max_grasp_shift', 'largest shift of the grasp points along the rim from the nominal (arc_centering) '
            'plan to avoid spokes', 'rad', 0.0, 1.5),
    ParamSpec('max_valve_radius', 0.3, 'valve data with a larger radius is rejected', 'm', (0.01, 1.0)),
    ParamSpec('grasp_min_grip_force', 1.0, 'Grasp ends only when both SoftHands report at least this grip (synergy '
              'joint effort, the motor current analog: 0 when the hand closed on air); otherwise re-grasp further '
              'along the rim; 0 = no check', 'N', (0.0, 500.0)),
)


def clik_gain_problem(gain: float, period: float) -> str:
    """'' or why ``gain`` [1/s] cannot run at the control ``period`` [s]: the streaming CLIK corrects
    (1 - gain x period) of the task error per tick; past 1 it overshoots, past 2 the set-points chatter at about
    the joint speed limit."""
    if gain * period < 1.0:
        return ''
    return (f'clik_gain {gain:g} 1/s x the control period {period:g} s must be < 1 (below '
            f'{1.0 / period:g} 1/s at this control_rate)')


def parameter_problem(new: Mapping[str, Any], max_rotate_angle: float, period: float, in_motion: str) -> str:
    """'' or why the parameters ``new`` (name: value, those being set together) cannot take effect, by the rules
    rclpy does not know: a zero ``default_rotate_angle``; a ``clik_gain`` too high for the control ``period``
    [s] (:func:`clik_gain_problem`); ``default_rotate_angle`` set while a motion runs (``in_motion``: its state,
    '' when none runs: it would re-define the angle of the Rotate running now, and what that Rotate counts as
    turned); ``|default_rotate_angle|`` above ``max_rotate_angle`` [rad] (the new one when it is set too)."""
    problem = array_problem('posture_stiffness', new['posture_stiffness'], 6) if 'posture_stiffness' in new else ''
    if problem:
        return problem
    angle = new.get('default_rotate_angle')
    if angle is not None and float(angle) == 0.0:
        return 'default_rotate_angle must be non-zero'
    if 'clik_gain' in new:
        problem = clik_gain_problem(float(new['clik_gain']), period)
        if problem:
            return problem
    if angle is None:
        return ''
    if in_motion:
        return f'default_rotate_angle cannot change while a motion runs ({in_motion}); set it once it is done'
    limit = float(new.get('max_rotate_angle', max_rotate_angle))
    if abs(float(angle)) > limit:
        return f'|default_rotate_angle| exceeds max_rotate_angle {limit:g} rad'
    return ''
