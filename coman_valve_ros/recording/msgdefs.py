"""Complete ``ros2msg`` message definitions and type hashes from installed interface files.

Pure module (no rclpy). rosbag2 stores, for every topic type, the "complete message definition": the
type's own ``.msg`` text followed by every dependent definition, each preceded by a line of 80 ``=``
and ``MSG: <type as written in the field>``. Dependencies are visited depth-first in sorted order and
each appears once (this mirrors rosbag2_cpp's LocalMessageDefinitionSource, so our bags carry the same
schema text as ``ros2 bag record`` would write). The ``.msg`` files are looked up in ``share/<pkg>/msg/``
of every ament prefix: ``AMENT_PREFIX_PATH`` entries, then the running interpreter's prefix (the venv is
an ament prefix), so ros2cli is not needed.
"""
from __future__ import annotations

import importlib
import json
import os
import re
import sys
from pathlib import Path
from typing import Any

DELIMITER = '=' * 80 + '\n'

# Same field-type pattern as rosbag2 ("foo_msgs/Bar" in "foo_msgs/Bar[] bar"); comments start with '#'.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                         'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
_MAX_DEPTH = 50


class MessageDefinitionError(LookupError):
    """A message type's definition could not be found or parsed; carries the type and searched dirs."""

    def __init__(self, type_name: str, reason: str, searched: list[str] | None = None) -> None:
        where = f' (searched: {", ".join(searched)})' if searched else ''
        super().__init__(f'message definition of {type_name!r}: {reason}{where}')
        self.type_name = type_name
        self.searched = searched or []


def ament_prefixes() -> list[Path]:
    """Ament prefixes to search, in priority order: AMENT_PREFIX_PATH, then ``sys.prefix``."""
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for extra in (Path(sys.prefix), Path(sys.base_prefix)):
        if extra not in prefixes:
            prefixes.append(extra)
    return prefixes


def split_type(type_name: str) -> tuple[str, str, str]:
    """``'pkg/msg/Name'`` or ``'pkg/Name'`` -> ``(pkg, 'msg', Name)``; raises on anything else."""
    parts = type_name.split('/')
    if len(parts) == 2:
        return parts[0], 'msg', parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise MessageDefinitionError(type_name, 'type name not of the form pkg/msg/Name')


class MessageDefinitionSource:
    """Finds ``.msg`` files under ament prefixes and builds rosbag2-style complete definitions."""

    def __init__(self, prefixes: list[Path] | None = None) -> None:
        self.prefixes = list(prefixes) if prefixes is not None else ament_prefixes()
        self._texts: dict[tuple[str, str, str], str] = {}
        self._full: dict[str, str] = {}

    def _find(self, type_name: str, ext: str) -> Path:
        pkg, ns, name = split_type(type_name)
        searched = []
        for prefix in self.prefixes:
            path = prefix / 'share' / pkg / ns / f'{name}{ext}'
            if path.is_file():
                return path
            searched.append(str(prefix / 'share' / pkg / ns))
        raise MessageDefinitionError(type_name, f'no {name}{ext} found', searched)

    def msg_text(self, type_name: str) -> str:
        """The raw text of the type's ``.msg`` file (comments kept, as rosbag2 stores it)."""
        key = split_type(type_name)
        if key not in self._texts:
            self._texts[key] = self._find(type_name, '.msg').read_text()
        return self._texts[key]

    @staticmethod
    def dependencies(text: str, package: str) -> list[str]:
        """Sorted non-primitive field types of a .msg text; bare names get ``package/`` prepended."""
        deps: set[str] = set()
        for match in _FIELD_TYPE.finditer(text):
            field_type = match.group(1)
            if field_type in _PRIMITIVES:
                continue
            deps.add(field_type if '/' in field_type else f'{package}/{field_type}')
        return sorted(deps)

    def full_text(self, type_name: str) -> str:
        """Complete ``ros2msg`` definition of ``type_name`` (e.g. ``'sensor_msgs/msg/JointState'``)."""
        if type_name in self._full:
            return self._full[type_name]
        seen: set[tuple[str, str, str]] = set()

        def append(name: str, depth: int) -> str:
            if depth <= 0:
                raise MessageDefinitionError(type_name, 'maximum nesting depth exceeded')
            text = self.msg_text(name)
            out = text
            for dep in self.dependencies(text, split_type(name)[0]):
                key = split_type(dep)
                if key not in seen:
                    seen.add(key)
                    out += '\n' + DELIMITER + f'MSG: {dep}\n' + append(dep, depth - 1)
            return out

        self._full[type_name] = append(type_name, _MAX_DEPTH)
        return self._full[type_name]

    def type_hash(self, type_name: str) -> str:
        """The RIHS01 type description hash from the installed ``.json`` file, or '' if unavailable."""
        try:
            data = json.loads(self._find(type_name, '.json').read_text())
        except (MessageDefinitionError, OSError, ValueError):
            return ''
        pkg, ns, name = split_type(type_name)
        for entry in data.get('type_hashes', []):
            if entry.get('type_name') == f'{pkg}/{ns}/{name}':
                return str(entry.get('hash_string', ''))
        return ''


def message_class(type_name: str) -> Any:
    """The Python message class of ``'pkg/msg/Name'`` (the generated package must be importable); ImportError,
    AttributeError or ValueError when it is not."""
    pkg, ns, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{ns}'), name)
