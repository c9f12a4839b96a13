"""One source per default: every node's ``PARAMETERS`` spec, its ``config/*.yaml`` and the pure dataclasses agree.

A spec built with :func:`coman_valve_ros.params.from_field` reads its default from the dataclass; one written
with a literal default and a ``field=`` is compared with it here. The YAML files repeat every default for users
(and ``ros2 run ... --params-file``), so they are compared name by name, value and type.
"""
from __future__ import annotations

import importlib
from pathlib import Path

import pytest
import yaml

from coman_valve_ros.params import ParamSpec, by_name, field_drift, flatten, yaml_drift

ROOT = Path(__file__).resolve().parents[1]
NODES = {   # node name: (module with PARAMETERS, config file)
    'sim_node': ('coman_valve_ros.nodes.sim_node', 'sim.yaml'),
    'walking_node': ('coman_valve_ros.nodes.walking_node', 'walking.yaml'),
    'manipulation_node': ('coman_valve_ros.nodes.manipulation_node', 'manipulation.yaml'),
    'impedance_planner_node': ('coman_valve_ros.nodes.impedance_planner_node', 'impedance.yaml'),
    'perception_node': ('coman_valve_ros.nodes.perception_node', 'perception.yaml'),
    'recorder_node': ('coman_valve_ros.nodes.recorder_node', 'recorder.yaml'),
    'robot_state_node': ('coman_valve_ros.nodes.robot_state_node', 'robot_state.yaml'),
    'markers_node': ('coman_valve_ros.nodes.markers_node', 'markers.yaml'),
    'console_node': ('coman_valve_ros.nodes.console_node', 'console.yaml'),
}


def _specs(node: str) -> tuple[ParamSpec, ...]:
    return tuple(importlib.import_module(NODES[node][0]).PARAMETERS)


def _yaml(node: str) -> dict:
    tree = yaml.safe_load((ROOT / 'config' / NODES[node][1]).read_text())
    return flatten(tree[node]['ros__parameters'])


@pytest.mark.parametrize('node', sorted(NODES))
def test_yaml_equals_spec(node: str) -> None:
    assert yaml_drift(_specs(node), _yaml(node)) == []


@pytest.mark.parametrize('node', sorted(NODES))
def test_spec_equals_dataclass_defaults(node: str) -> None:
    specs = _specs(node)
    by_name(specs)      # no name twice
    assert field_drift(specs) == []


@pytest.mark.parametrize('node', sorted(NODES))
def test_every_spec_is_documented(node: str) -> None:
    undocumented = [s.name for s in _specs(node) if len(s.description) < 8]
    assert undocumented == []


def test_drift_is_reported() -> None:
    """The checks above can fail: a changed YAML value, a missing or unknown name, an int for a double, and a
    spec that disagrees with its dataclass field are each reported."""
    from dataclasses import dataclass

    @dataclass
    class Config:
        gain: float = 2.0

    spec = ParamSpec('gain', 3.0, 'a gain of the test', '1/s', (0.0, 10.0), field=(Config, 'gain'))
    assert field_drift([spec]) == ["gain: 3.0 in the spec, 2.0 in Config.gain"]
    assert yaml_drift([spec], {'gain': 3.0}) == []
    assert yaml_drift([spec], {'gain': 3}) != []            # an integer where a double is declared
    assert yaml_drift([spec], {'gain': 4.0}) != []
    assert yaml_drift([spec], {}) != []
    assert yaml_drift([spec], {'gain': 3.0, 'other': 1}) != []
    with pytest.raises(ValueError, match='outside'):
        ParamSpec('gain', 30.0, 'a gain of the test', '1/s', (0.0, 10.0))
