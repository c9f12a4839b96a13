"""The hand-written CDR layouts of transport/cdr.py equal the message definitions they restate.

Each ``Layout`` lists a message's fields after its header; here the same list is derived from the generated
message class (``get_fields_and_field_types()``), so an edit to a ``.msg`` that the layout does not follow fails
here instead of corrupting bytes on the wire.
"""
from __future__ import annotations

import importlib

import pytest

from coman_valve_ros.transport import cdr

#: float64 count of the nested geometry types the layouts flatten
NESTED_DOUBLES = {'geometry_msgs/Wrench': 6, 'geometry_msgs/Pose': 7, 'geometry_msgs/Quaternion': 4,
                  'geometry_msgs/Vector3': 3}


def _message_class(type_name: str) -> type:
    package, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


def _expected(msg_class: type, prefix: str = '') -> list[tuple]:
    """(kind, name, n) of every field after the header, nested coman_valve_msgs types expanded with a prefix."""
    out: list[tuple] = []
    for name, kind in msg_class.get_fields_and_field_types().items():
        if name == 'header' and not prefix:
            continue
        full = prefix + name
        if kind == 'string':
            out.append(('string', full))
        elif kind == 'sequence<string>':
            out.append(('strings', full))
        elif kind == 'sequence<double>':
            out.append(('seq', full))
        elif kind == 'boolean':
            out.append(('bool', full))
        elif kind == 'double':
            out.append(('fixed', full, 1))
        elif kind.startswith('double['):
            out.append(('fixed', full, int(kind[7:-1])))
        elif kind in NESTED_DOUBLES:
            out.append(('fixed', full, NESTED_DOUBLES[kind]))
        elif kind.startswith('coman_valve_msgs/'):
            out += _expected(_message_class(kind.replace('/', '/msg/')), full + '.')
        else:
            raise AssertionError(f'{full}: field type {kind} is not one the layouts know')
    return out


def _actual(layout: cdr.Layout) -> list[tuple]:
    # 'zeros' is a 'fixed' block that is always encoded as zeros: the same bytes on the wire
    return [('fixed', *item[1:]) if item[0] == 'zeros' else tuple(item) for item in (*layout.text, *layout.numbers)]


LAYOUTS = {name: value for name, value in vars(cdr).items() if isinstance(value, cdr.Layout)}


def test_every_layout_is_checked() -> None:
    assert set(LAYOUTS) >= {'JOINT_STATE', 'WRENCH_STAMPED', 'JOINT_IMPEDANCE_COMMAND', 'IMU', 'ARM_TARGETS',
                            'IMPEDANCE_STATE'}


@pytest.mark.parametrize('name', sorted(LAYOUTS))
def test_layout_equals_message_definition(name: str) -> None:
    layout = LAYOUTS[name]
    assert _actual(layout) == _expected(_message_class(layout.type_name))


def test_a_drifted_layout_is_caught() -> None:
    drifted = cdr.Layout(cdr.ARM_TARGETS.type_name, cdr.ARM_TARGETS.text, cdr.ARM_TARGETS.numbers[:-1])
    assert _actual(drifted) != _expected(_message_class(drifted.type_name))
