"""Broken interface sources or a missing compiler stop `make` with a clear message, installing nothing."""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MSGS_STAMP = REPO / '.venv' / '.stamps' / 'msgs'


def run_make_msgs(tmp_path: Path, msg_src: Path, extra_env: dict[str, str] | None = None):
    env = dict(os.environ, **(extra_env or {}))
    env.pop('MAKEFLAGS', None)
    prefix = tmp_path / 'prefix'
    before = MSGS_STAMP.stat().st_mtime_ns if MSGS_STAMP.exists() else None
    result = subprocess.run(
        ['make', '--no-print-directory', '-o', '.venv/.stamps/deps', 'msgs', f'MSG_SRC={msg_src}',
         f'MSG_BUILD={tmp_path / "build"}', f'MSG_PREFIX={prefix}'],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert 'Nothing to be done' not in result.stdout, 'make did not even try: the test would prove nothing'
    after = MSGS_STAMP.stat().st_mtime_ns if MSGS_STAMP.exists() else None
    return result, prefix, before, after


def fresh_copy(tmp_path: Path) -> Path:
    """A copy of msg_defs/ newer than the set-up stamp, so make must rebuild it."""
    src = tmp_path / 'msg_defs'
    shutil.copytree(REPO / 'msg_defs', src, copy_function=shutil.copyfile)  # copyfile: new mtimes
    return src


def broken_copy(tmp_path: Path) -> Path:
    src = fresh_copy(tmp_path)
    with open(src / 'msg' / 'ValveData.msg', 'a') as f:
        f.write('float64[ radius_typo this is not a field\n')
    return src


def test_msg_syntax_error_is_reported_clearly(tmp_path):
    result, prefix, before, after = run_make_msgs(tmp_path, broken_copy(tmp_path))
    assert result.returncode != 0
    assert 'ERROR: coman_valve_msgs' in result.stderr
    assert 'ValveData' in result.stderr  # the offending file is named
    assert not (prefix / 'share' / 'coman_valve_msgs').exists()  # nothing half-installed
    assert before == after  # the real set-up stamp is untouched, so the next make retries


def test_missing_compiler_is_reported_clearly(tmp_path):
    result, prefix, before, after = run_make_msgs(tmp_path, fresh_copy(tmp_path),
                                                  {'CC': '/nonexistent/cc-missing'})
    assert result.returncode != 0
    assert "ERROR: coman_valve_msgs: '/nonexistent/cc-missing' not found" in result.stderr
    assert 'compiler' in result.stderr
    assert not prefix.exists()
    assert before == after
