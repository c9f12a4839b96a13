"""Hand position tracking of a recorded run: how far the measured hands are from where the motion wanted them.

From a bag with /coman/manipulation/arm_targets (desired hand poses in torso, the phase) and /coman/joint_states
(the measured arms; hand positions by forward kinematics of the URDF model, core.kinematics): the error
``|p_desired - p_measured|`` [mm] of each hand

* at the end of every Reach (the last ArmTargets of each run of phase 'reach', against the joint_states
  received last before it): how well the compliant arm reached the pre-grasp pose;
* during Rotate, sampled every ``period`` [s] of bag time (median, 95th percentile, max): how far the hands lag
  the rim arc while the valve's friction resists and Eq. (6) adapts k_x (the error along hand x is e_x).

No rclpy: messages are decoded from the bag's own schemas, like :mod:`coman_valve_ros.tools.plots`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
from coman_valve_ros.interfaces import ArmPhase
from coman_valve_ros.recording import BagReader
from coman_valve_ros.tools.plots import bag_decoders

PHASE_REACH, PHASE_ROTATE = ArmPhase.REACH.value, ArmPhase.ROTATE.value


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {'median': round(float(np.median(a)), 2), 'p95': round(float(np.percentile(a, 95)), 2),
            'max': round(float(np.max(a)), 2), 'samples': int(a.size)}


class _Tracker:
    """Hand position errors [mm] from ArmTargets and joint_states samples given in bag order."""

    def __init__(self, kin: DualArmKinematics, period: float) -> None:
        self.kin, self.period = kin, period
        self.reach_end: dict[str, list[float]] = {a: [] for a in ARMS}
        self.rotate: dict[str, list[float]] = {a: [] for a in ARMS}
        self._targets: Any = None          # the latest decoded ArmTargets
        self._js_raw: bytes | None = None  # the latest joint_states, undecoded
        self._t_rotate = -np.inf           # bag time of the last Rotate sample [s]

    def errors(self, js: Any, targets: Any) -> dict[str, float]:
        """|p_d - p_m| [mm] per arm for a decoded joint_states and ArmTargets."""
        self.kin.update_positions(list(js.name), np.asarray(js.position, dtype=float))
        p, _, _ = self.kin.hands()
        out = {}
        for k, arm in enumerate(ARMS):
            pos = getattr(targets, f'{arm}_hand').position
            out[arm] = float(np.linalg.norm(np.array([pos.x, pos.y, pos.z]) - p[k])) * 1e3
        return out

    def on_targets(self, msg: Any, decode_js: Any) -> None:
        prev = self._targets
        if prev is not None and prev.phase == PHASE_REACH and msg.phase != PHASE_REACH and self._js_raw is not None:
            for arm, e in self.errors(decode_js(self._js_raw), prev).items():
                self.reach_end[arm].append(round(e, 2))
        self._targets = msg

    def on_joint_states(self, raw: bytes, t: float, decode_js: Any) -> None:
        self._js_raw = raw
        tg = self._targets
        if tg is not None and tg.phase == PHASE_ROTATE and t - self._t_rotate >= self.period:
            self._t_rotate = t
            for arm, e in self.errors(decode_js(raw), tg).items():
                self.rotate[arm].append(e)

    def report(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if any(self.reach_end.values()):
            out['reach_end_mm'] = {a: v for a, v in self.reach_end.items()}
        if any(self.rotate.values()):
            out['rotate_mm'] = {a: _stats(v) for a, v in self.rotate.items() if v}
        return out


def hand_position_errors(path: str | Path, recover: bool = False, period: float = 0.02,
                         kin: DualArmKinematics | None = None) -> dict[str, Any]:
    """The hand position errors of the bag at ``path`` (see module doc): ``{'reach_end_mm': {arm: [per Reach]},
    'rotate_mm': {arm: {median, p95, max, samples}}}`` [mm]; {} when the bag lacks either topic (or both
    phases)."""
    reader = BagReader(path, recover=recover)
    decoders = bag_decoders(reader, {names.ARM_TARGETS, names.JOINT_STATES})
    if len(decoders) < 2:
        return {}
    tracker = _Tracker(kin if kin is not None else DualArmKinematics.from_urdf(), period)
    decode_js = decoders[names.JOINT_STATES]
    for raw in reader.messages(set(decoders)):
        if raw.topic == names.ARM_TARGETS:
            tracker.on_targets(decoders[names.ARM_TARGETS](raw.data), decode_js)
        else:
            tracker.on_joint_states(raw.data, raw.log_time * 1e-9, decode_js)
    return tracker.report()
