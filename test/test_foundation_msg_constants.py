"""coman_valve_ros.interfaces equals the constants of the generated coman_valve_msgs classes."""
from __future__ import annotations

import pytest

from coman_valve_ros import interfaces
from coman_valve_ros.interfaces import (ApproachOutcome, ArmPhase, BaseStepStatusCode, ManipulationCommandWord,
                                        WalkingStateName)


def _constants(msg_class: type) -> dict[str, object]:
    # rosidl keeps a message's constants in its metaclass's private __constants (PHASE_HOLD, ...)
    meta = type(msg_class)
    return dict(getattr(meta, f'_{meta.__name__}__constants'))


def _msg(name: str) -> type:
    from coman_valve_msgs import msg
    return getattr(msg, name)


@pytest.mark.parametrize('enum, msg_name, prefix', [
    (BaseStepStatusCode, 'BaseStepStatus', ''),
    (WalkingStateName, 'WalkingState', ''),
    (ArmPhase, 'ArmTargets', 'PHASE_'),
    (ManipulationCommandWord, 'ManipulationCommand', ''),
])
def test_enum_equals_message_constants(enum, msg_name, prefix) -> None:
    constants = {k[len(prefix):]: v for k, v in _constants(_msg(msg_name)).items() if k.startswith(prefix)}
    assert constants, f'no constants found on {msg_name}'
    assert interfaces.names_of(enum) == constants


def test_approach_outcome_equals_action_result_constants() -> None:
    from coman_valve_msgs.action import ApproachValve
    constants = {k[len('OUTCOME_'):]: v for k, v in _constants(ApproachValve.Result).items()
                 if k.startswith('OUTCOME_')}
    assert interfaces.names_of(ApproachOutcome) == constants


def test_drift_is_detected() -> None:
    """The comparison above is not vacuous: a renamed or renumbered member differs."""
    constants = {k: v for k, v in _constants(_msg('BaseStepStatus')).items()}
    changed = dict(interfaces.names_of(BaseStepStatusCode), ABORTED=5)
    assert changed != constants
