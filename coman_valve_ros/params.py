"""One declarative parameter spec per node: name, default, unit, description, range or choices, read-only.

Pure (no rclpy): each node module lists its specs as ``PARAMETERS`` and declares them with
:func:`coman_valve_ros.nodes.common.declare_specs`; a spec that configures a field of a pure dataclass
(``MotionConfig``, ``ImpedanceConfig``, ...) takes its default from that field (:func:`from_field`), so a default
is written once in code; ``config/*.yaml`` repeat them for users and are tested against the specs
(:func:`yaml_drift`) and the specs against the dataclasses (:func:`field_drift`). rclpy itself enforces the
type, the range (NaN included: it is in no range) and read-only, on declare and on set; the nodes check only
the choices (:func:`choice_problem`) and their cross-parameter rules.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

#: Python types a parameter may have (rclpy: bool, integer, double, string, double array, string array)
Value = bool | int | float | str | tuple


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter.

    Attributes:
        name: parameter name (dots group it, e.g. ``placement.distance_min``).
        default: default value; its Python type is the parameter type (a float default declares a double, a tuple
            of floats a double array, of str a string array).
        description: what it does, one line (the unit goes in ``unit``).
        unit: unit in brackets' form without the brackets, e.g. ``m/s``, ``rad``, ``Hz sim``; '' = unitless.
        range: inclusive (min, max) for numbers, or None.
        choices: allowed values of a string, or None.
        read_only: fixed after start-up (rclpy refuses a later set).
        field: ``(DataclassType, field_name)`` this parameter configures, or None: its default must equal the
            field's (checked by the tests, and guaranteed when built with :func:`from_field`).
    """

    name: str
    default: Value
    description: str
    unit: str = ''
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    field: tuple[type, str] | None = None

    def __post_init__(self) -> None:
        if self.range is not None and not self.range[0] <= self.range[1]:
            raise ValueError(f'parameter {self.name}: empty range {self.range}')
        if self.choices is not None and self.default not in self.choices:
            raise ValueError(f'parameter {self.name}: default {self.default!r} not in {list(self.choices)}')
        problem = range_problem(self, self.default)
        if problem:
            raise ValueError(f'parameter {self.name}: default {problem}')

    @property
    def full_description(self) -> str:
        """The description with its unit, as ROS tools show it: ``'... [m/s]'``."""
        return f'{self.description} [{self.unit}]' if self.unit else self.description


def field_default(cls: type, name: str) -> Any:
    """The default of dataclass ``cls``'s field ``name`` (``default_factory`` called); KeyError if none."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
            raise KeyError(f'{cls.__name__}.{name} has no default')
    raise KeyError(f'{cls.__name__} has no field {name!r}')


def from_field(cls: type, field_name: str, description: str, unit: str = '', *, name: str | None = None,
               cast: type | None = None, **kwargs: Any) -> ParamSpec:
    """A spec whose default is dataclass ``cls``'s field ``field_name`` (the single source of that default);
    ``name``: the parameter name if not the field's (e.g. with a prefix); ``cast``: the parameter type if it is
    not the field's (e.g. ``float`` for a field typed ``float`` whose default is written ``2``)."""
    default = field_default(cls, field_name)
    if isinstance(default, list):
        default = tuple(default)
    if cast is not None:
        default = cast(default)
    return ParamSpec(name or field_name, default, description, unit, field=(cls, field_name), **kwargs)


def range_problem(spec: ParamSpec, value: Any) -> str:
    """'' or why ``value`` is outside ``spec.range`` (NaN is outside every range)."""
    if spec.range is None or isinstance(value, (bool, str, tuple, list)):
        return ''
    low, high = spec.range
    if not (isinstance(value, (int, float)) and math.isfinite(float(value)) and low <= value <= high):
        return f'{value!r} outside [{low:g}, {high:g}]'
    return ''


def choice_problem(specs: Mapping[str, ParamSpec], name: str, value: Any) -> str:
    """'' or ``'name: value not in [...]'`` for a string parameter with choices (rclpy has no choice list)."""
    spec = specs.get(name)
    if spec is None or spec.choices is None or value in spec.choices:
        return ''
    return f'{name}: {value!r} not in {list(spec.choices)}'


def array_problem(name: str, value: Any, size: int) -> str:
    """'' or why ``value`` cannot be the array parameter ``name``: not ``size`` finite positive numbers (rclpy
    checks an array's element type, not its length or range)."""
    v = list(value)
    if len(v) != size or not all(math.isfinite(float(x)) and float(x) > 0.0 for x in v):
        return f'{name} needs {size} finite positive values'
    return ''


def by_name(specs: Iterable[ParamSpec]) -> dict[str, ParamSpec]:
    """``{name: spec}``; ValueError on a name given twice."""
    out: dict[str, ParamSpec] = {}
    for s in specs:
        if s.name in out:
            raise ValueError(f'parameter {s.name} specified twice')
        out[s.name] = s
    return out


def build(cls: type, values: Mapping[str, Any], specs: Iterable[ParamSpec], **extra: Any) -> Any:
    """An instance of dataclass ``cls`` with every field that a spec of ``specs`` configures set from
    ``values`` (keyed by parameter name), the other fields at their defaults, plus ``extra`` fields."""
    kwargs: dict[str, Any] = {}
    for s in specs:
        if s.field is not None and s.field[0] is cls:
            kwargs[s.field[1]] = values[s.name]
    kwargs.update(extra)
    return cls(**kwargs)


# --------------------------------------------------------------------------------- config/*.yaml
def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """A nested ``ros__parameters`` mapping as ``{dotted.name: value}``, as rclpy reads a params file."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def yaml_drift(specs: Sequence[ParamSpec], parameters: Mapping[str, Any],
               allowed_extra: Iterable[str] = ('use_sim_time',)) -> list[str]:
    """How a node's ``ros__parameters`` mapping (loaded from its YAML) differs from ``specs``: a missing or
    unknown name, a different value or type. [] = they agree."""
    problems = []
    table = by_name(specs)
    for name, s in table.items():
        if name not in parameters:
            problems.append(f'{name}: missing (spec default {s.default!r})')
            continue
        v = parameters[name]
        if isinstance(v, list):
            v = tuple(v)
        if type(v) is not type(s.default) or v != s.default:
            problems.append(f'{name}: {v!r} in the file, {s.default!r} in the spec')
    for name in parameters:
        if name not in table and name not in allowed_extra:
            problems.append(f'{name}: in the file, not a parameter of the node')
    return problems


def field_drift(specs: Iterable[ParamSpec]) -> list[str]:
    """Specs whose default differs from the dataclass field they configure. [] = they agree."""
    problems = []
    for s in specs:
        if s.field is None:
            continue
        cls, name = s.field
        want = field_default(cls, name)
        if isinstance(want, list):
            want = tuple(want)
        if want != s.default:
            problems.append(f'{s.name}: {s.default!r} in the spec, {want!r} in {cls.__name__}.{name}')
    return problems
