"""The code keeps the shape a newcomer can take over: small node shells, short functions.

Complexity (cyclomatic, at most 15 per function) is checked by ruff (``ruff.toml``, ``make lint``); this test
checks what ruff does not: node files of at most 400 lines and functions of at most 80 lines. A documented
numeric hot path (its docstring says ``Numeric hot path``, with why it is one piece) is exempt from the length.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_NODE_FILE_LINES = 400
MAX_FUNCTION_LINES = 80
HOT_PATH = 'Numeric hot path'


def _long_functions(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            if length > MAX_FUNCTION_LINES and HOT_PATH not in (ast.get_docstring(node) or ''):
                out.append(f'{path.relative_to(ROOT)}:{node.lineno} {node.name} ({length} lines)')
    return out


def _python_files() -> list[Path]:
    return sorted([*(ROOT / 'coman_valve_ros').rglob('*.py'), *(ROOT / 'test').rglob('*.py'),
                   *(ROOT / 'sim').rglob('*.py')])


def test_node_files_are_small_shells() -> None:
    nodes = sorted((ROOT / 'coman_valve_ros' / 'nodes').glob('*_node.py'))
    assert nodes
    too_long = {p.name: n for p in nodes if (n := len(p.read_text().splitlines())) > MAX_NODE_FILE_LINES}
    assert not too_long, f'node files above {MAX_NODE_FILE_LINES} lines: {too_long}'


def test_functions_are_short() -> None:
    long = [f for p in _python_files() for f in _long_functions(p)]
    assert not long, f'functions above {MAX_FUNCTION_LINES} lines:\n' + '\n'.join(long)


def test_the_length_check_sees_a_long_function(tmp_path: Path) -> None:
    body = '\n'.join(f'    x{i} = {i}' for i in range(MAX_FUNCTION_LINES))
    (tmp_path / 'm.py').write_text(f'def f():\n{body}\n\n\ndef g():\n    """{HOT_PATH}: one loop."""\n{body}\n')
    global ROOT
    root, ROOT = ROOT, tmp_path
    try:
        assert [s.split()[1] for s in _long_functions(tmp_path / 'm.py')] == ['f']
    finally:
        ROOT = root
