"""The package is laid out for `ros2 run`: in the venv prefix, and in a colcon install.

`ros2 run <pkg> <exe>` needs the marker share/ament_index/resource_index/packages/<pkg>, the prefix on
AMENT_PREFIX_PATH, and an executable at <prefix>/lib/<pkg>/<exe>. ros2cli is not on PyPI, so this test
resolves executables the way ros2run does (ament_index_python's package prefix + lib/<pkg>/<exe>).
"""
from __future__ import annotations

import ast
import re
import os
import shutil
import subprocess
import sys
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'coman_valve_ros'
VENV = Path(sys.prefix)


def declared_executables() -> list[str]:
    """Executable names declared in setup.py's EXECUTABLES dict (parsed, not imported)."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', None) == 'EXECUTABLES':
            return [key.value for key in node.value.keys]
    raise AssertionError('setup.py has no EXECUTABLES')


def ros2run_resolve(prefix_path: str, executable: str) -> Path:
    """What `ros2 run coman_valve_ros <executable>` would execute, given AMENT_PREFIX_PATH."""
    code = ('import sys, ament_index_python as a; '
            f'print(a.get_package_prefix("{PACKAGE}"))')
    env = dict(os.environ, AMENT_PREFIX_PATH=prefix_path)
    prefix = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                            check=True, timeout=60).stdout.strip()
    return Path(prefix) / 'lib' / PACKAGE / executable


def check_prefix_layout(prefix: Path) -> None:
    assert (prefix / 'share/ament_index/resource_index/packages' / PACKAGE).is_file()
    assert (prefix / 'share' / PACKAGE / 'package.xml').is_file()
    for exe in declared_executables():
        path = prefix / 'lib' / PACKAGE / exe
        assert path.is_file() and os.access(path, os.X_OK), path
        text = path.read_text()
        assert text.startswith('#!'), path
        # An entry-point wrapper of this package (setuptools spells the dist name with dashes).
        assert re.search(r'coman[-_]valve[-_]ros', text) and exe in text, path


def test_setup_cfg_puts_scripts_where_ros2_run_looks():
    cfg = (REPO / 'setup.cfg').read_text()
    assert 'script_dir=$base/lib/coman_valve_ros' in cfg
    assert 'install_scripts=$base/lib/coman_valve_ros' in cfg
    assert (REPO / 'resource' / PACKAGE).is_file()


def test_venv_is_an_ament_prefix_with_our_executables():
    check_prefix_layout(VENV)
    config = VENV / 'share' / PACKAGE / 'config'
    assert sorted(p.name for p in config.glob('*.yaml')) == sorted(p.name for p in (REPO / 'config').glob('*.yaml'))
    for exe in declared_executables():
        assert ros2run_resolve(str(VENV), exe) == VENV / 'lib' / PACKAGE / exe
        on_path = shutil.which(exe, path=str(VENV / 'bin'))
        assert on_path is not None, f'{exe} not on the venv PATH'
        assert Path(on_path).resolve() == (VENV / 'lib' / PACKAGE / exe).resolve()
    # The interface package is in the same prefix.
    assert (VENV / 'share/ament_index/resource_index/packages/coman_valve_msgs').is_file()


def test_colcon_discovers_both_packages_when_named():
    colcon = shutil.which('colcon', path=str(VENV / 'bin'))
    assert colcon, 'colcon is in requirements.txt'
    out = subprocess.run([colcon, 'list', '--paths', str(REPO), str(REPO / 'msg_defs')], capture_output=True,
                         text=True, check=True, timeout=120, cwd=REPO).stdout
    rows = {line.split('\t')[0]: line for line in out.splitlines() if '\t' in line}
    assert 'ros.ament_python' in rows['coman_valve_ros']
    assert 'ros.ament_cmake' in rows['coman_valve_msgs']
    # Without naming msg_defs/, colcon does not look inside the package folder (README says so).
    out = subprocess.run([colcon, 'list', '--paths', str(REPO)], capture_output=True, text=True, check=True,
                         timeout=120, cwd=REPO).stdout
    assert 'coman_valve_msgs' not in out


def test_colcon_build_lays_out_a_ros2_run_prefix(tmp_path):
    colcon = shutil.which('colcon', path=str(VENV / 'bin'))
    work = tmp_path / 'ws'
    work.mkdir()
    result = subprocess.run(
        [colcon, '--log-base', str(work / 'log'), 'build', '--paths', str(REPO), '--packages-select', PACKAGE,
         '--build-base', str(work / 'build'), '--install-base', str(work / 'install')],
        capture_output=True, text=True, timeout=300, cwd=work)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    prefix = work / 'install' / PACKAGE
    check_prefix_layout(prefix)
    # config/ and sim/ are installed as package data.
    assert (prefix / 'share' / PACKAGE / 'config').is_dir()
    assert ros2run_resolve(f'{prefix}{os.pathsep}{VENV}', 'sim_node') == prefix / 'lib' / PACKAGE / 'sim_node'
    # The scenario runner and the model lookup find that install through the ament index (a colcon or apt
    # install: sys.prefix is /usr there, and the runner used to look for its executables only under it).
    probe = subprocess.run(
        [sys.executable, '-c', 'from coman_valve_ros.model import package_prefixes; '
         'print(package_prefixes()[0])'],
        capture_output=True, text=True, timeout=60,
        env={**os.environ, 'AMENT_PREFIX_PATH': f'{prefix}{os.pathsep}{VENV}'})
    assert probe.stdout.strip() == str(prefix), probe.stdout + probe.stderr
