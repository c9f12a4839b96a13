"""config/sim.yaml mirrors the declared parameters of sim_node; invalid values are rejected."""
from __future__ import annotations

from pathlib import Path

import yaml
from rclpy.parameter import Parameter

from coman_valve_ros.nodes.sim_node import PARAMETERS, SimNode

YAML = Path(__file__).resolve().parents[1] / 'config' / 'sim.yaml'


def _flatten(d: dict, prefix: str = '') -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f'{prefix}{k}.'))
        else:
            out[f'{prefix}{k}'] = v
    return out


def test_yaml_matches_declared_defaults():
    flat = _flatten(yaml.safe_load(YAML.read_text())['sim_node']['ros__parameters'])
    assert set(flat) == {s.name for s in PARAMETERS}
    for name, default in ((s.name, s.default) for s in PARAMETERS):
        assert flat[name] == default and type(flat[name]) is type(default), name


def test_invalid_parameters_are_rejected(ros):
    node = ros.add(SimNode(context=ros.context, parameter_overrides=[
        Parameter('clock_mode', value='lockstep'), Parameter('camera_enabled', value=False)]))
    for name, value in (('real_time_factor', -1.0), ('clock_mode', 'fast'), ('depth_dropout', 1.5),
                        ('lockstep_timeout', float('nan'))):
        res = node.set_parameters([Parameter(name, value=value)])[0]
        assert not res.successful, name
        assert res.reason
    assert node.set_parameters([Parameter('real_time_factor', value=2.0)])[0].successful
    res = node.set_parameters([Parameter('steps_per_tick', value=3)])[0]      # read-only after start
    assert not res.successful
