"""A busy machine on demand: processes that each spin one core, for checking that a lockstep mission's outcome
does not depend on the machine's speed (test/test_mission.py, and by hand beside ``make demo``).

    python -m coman_valve_ros.testing.cpu_load            # 2 CPU-bound processes until Ctrl-C
    python -m coman_valve_ros.testing.cpu_load 3 600      # 3 of them for 600 s

Pure: no rclpy.
"""
from __future__ import annotations

import argparse
import contextlib
import subprocess
import time
from collections.abc import Iterator


@contextlib.contextmanager
def cpu_bound_processes(count: int) -> Iterator[list[subprocess.Popen]]:
    """``count`` processes spinning a core each while the block runs; killed and reaped after it."""
    procs = [subprocess.Popen(['/bin/sh', '-c', 'while :; do :; done']) for _ in range(count)]
    try:
        yield procs
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='cpu_load', description=__doc__.split('\n\n')[0])
    parser.add_argument('count', type=int, nargs='?', default=2, help='CPU-bound processes [-] (default: 2)')
    parser.add_argument('seconds', type=float, nargs='?', default=0.0,
                        help='how long [s wall] (default: 0 = until Ctrl-C)')
    args = parser.parse_args(argv)
    if args.count < 0 or not args.seconds >= 0.0:
        parser.error('count and seconds must be >= 0')
    with cpu_bound_processes(args.count):
        try:
            time.sleep(args.seconds if args.seconds > 0.0 else 1e9)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
