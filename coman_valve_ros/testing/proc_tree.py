"""Process-tree helpers for tests and benchmarks that kill nodes started by the scenario runner (Linux /proc).

Pure: no rclpy. Used to find a node's process among a runner's descendants by its executable name, and to
check afterwards that none of them survived (an orphan), and to stop a runner that is still going.
"""
from __future__ import annotations

import signal
import subprocess
from pathlib import Path
from typing import Any


def cmdline(pid: int) -> str:
    """The process's command line ('' when it is gone)."""
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace').strip()
    except OSError:
        return ''


def descendants(pid: int) -> dict[int, str]:
    """All live descendants of ``pid`` -> their command lines (children of every thread, recursively)."""
    found: dict[int, str] = {}
    todo = [pid]
    while todo:
        parent = todo.pop()
        for children in Path(f'/proc/{parent}/task').glob('*/children'):
            try:
                kids = [int(k) for k in children.read_text().split()]
            except (OSError, ValueError):
                continue
            for kid in kids:
                if kid not in found:
                    found[kid] = cmdline(kid)
                    todo.append(kid)
    return found


def find_node(pid: int, executable: str) -> int | None:
    """The descendant of ``pid`` running the node executable ``executable`` (e.g. 'walking_node'), or None."""
    for kid, line in descendants(pid).items():
        if any(Path(word).name == executable for word in line.split()[:2]):
            return kid
    return None


def alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie (a zombie has exited, only its parent has not reaped it)."""
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return False
    return stat.rsplit(')', 1)[1].split()[0] != 'Z'


def interrupt_then_kill(proc: Any, timeout: float = 30.0) -> Any:
    """SIGINT a ``subprocess.Popen`` still running (a runner then stops its own nodes), SIGKILL it if it has not
    exited within ``timeout`` [s wall]; waits for it either way. Returns what it wrote to a piped stdout (None
    when stdout is not a pipe)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out
