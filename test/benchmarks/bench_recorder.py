"""Benchmark: recorder_node throughput, loss and CPU for 500 Hz JointState + 10 Hz 640x480 rgb8 images,
against the raw ``mcap`` writer writing the same bytes. Prints one JSON object.

    .venv/bin/python test/benchmarks/bench_recorder.py [--duration 10] [--compression zstd]

The recorder runs as its own process (``python -m coman_valve_ros.nodes.recorder_node``, no rate limits);
this process publishes on a fixed schedule. Recorder CPU is read from /proc over the publishing window.
The raw-writer limit is the CPU time mcap-python needs to write exactly the recorded messages (same
chunk size and compression) in a tight loop; ``cpu_ratio_to_raw_writer`` = recorder CPU / that CPU.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.testing.ros_harness import isolate_dds

CLK_TCK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process [s]."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def peak_rss_mb(pid: int) -> float:
    """Peak resident memory (VmHWM) of a process [MB]."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmHWM:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


CHUNK_SIZE = 4 * 1024 * 1024   # [bytes] the recorder's and the raw writer's mcap chunk size


def start_recorder(out: Path, compression: str) -> subprocess.Popen:
    """recorder_node as its own process, writing run ``bench`` into ``out`` with no rate limits."""
    return subprocess.Popen(
        [sys.executable, '-m', 'coman_valve_ros.nodes.recorder_node', '--ros-args',
         '-p', 'use_sim_time:=false', '-p', f'output_dir:={out}', '-p', 'run_name:=bench',
         '-p', "rate_limits:=['']", '-p', f'compression:={compression}',
         '-p', f'chunk_size:={CHUNK_SIZE}', '-p', 'discovery_period:=0.2'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_subscribed(proc: subprocess.Popen, publishers: list, timeout: float = 30.0) -> None:
    """Until the recorder subscribed to every publisher (RuntimeError after ``timeout`` [s] or if it exited)."""
    deadline = time.monotonic() + timeout
    while any(pub.get_subscription_count() == 0 for pub in publishers):
        if time.monotonic() > deadline or proc.poll() is not None:
            raise RuntimeError('recorder_node did not subscribe within 30 s')
        time.sleep(0.05)


def publish_schedule(node, js_pub, img_pub, duration: float, js_rate: float, image_rate: float,
                     wall0: float) -> tuple[dict[str, int], float]:
    """Publish JointState at ``js_rate`` and camera-like 640x480 rgb8 frames at ``image_rate`` [Hz] from
    ``wall0`` for ``duration`` [s]; returns the messages sent per topic and the worst lateness [s]."""
    from sensor_msgs.msg import Image, JointState

    joints = [*names.ROBOT_JOINTS, *names.HAND_SYNERGY_JOINTS.values()]
    js = JointState(name=joints, position=[0.0] * len(joints), velocity=[0.0] * len(joints),
                    effort=[0.0] * len(joints))
    rng = np.random.default_rng(0)
    # A camera-like frame: smooth gradient + sensor noise (compresses like a real image, not like zeros).
    base = np.add.outer(np.arange(480), np.arange(640)).astype(np.uint8)
    img = Image(height=480, width=640, encoding='rgb8', step=640 * 3)
    img.header.frame_id = names.FRAME_CAMERA
    sent = {names.JOINT_STATES: 0, names.CAMERA_COLOR: 0}
    next_js, next_img = wall0, wall0
    late_max = 0.0
    while True:
        now = time.monotonic()
        if now - wall0 >= duration:
            break
        if now >= next_js:
            late_max = max(late_max, now - next_js)
            js.position = [float(sent[names.JOINT_STATES])] * len(joints)
            js.header.stamp = node.get_clock().now().to_msg()
            js_pub.publish(js)
            sent[names.JOINT_STATES] += 1
            next_js += 1.0 / js_rate
        if now >= next_img:
            noise = rng.integers(0, 8, (480, 640, 3), dtype=np.uint8)
            img.data = (base[:, :, None] + noise + sent[names.CAMERA_COLOR]).tobytes()
            img.header.stamp = node.get_clock().now().to_msg()
            img_pub.publish(img)
            sent[names.CAMERA_COLOR] += 1
            next_img += 1.0 / image_rate
        time.sleep(max(0.0, min(next_js, next_img) - time.monotonic()))
    return sent, late_max


def record(proc: subprocess.Popen, args: argparse.Namespace) -> dict:
    """Publish the schedule to the running recorder, stop it; its CPU time over the window [s], the window
    [s wall], its peak RSS [MB], what was sent and the publisher's worst lateness [s]."""
    import rclpy
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import Image, JointState

    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    try:
        js_pub = node.create_publisher(JointState, names.JOINT_STATES, QoSProfile(depth=100))
        img_pub = node.create_publisher(Image, names.CAMERA_COLOR, QoSProfile(depth=10))
        wait_subscribed(proc, [js_pub, img_pub])
        time.sleep(0.5)
        cpu0, wall0 = cpu_seconds(proc.pid), time.monotonic()
        sent, late_max = publish_schedule(node, js_pub, img_pub, args.duration, args.js_rate, args.image_rate,
                                          wall0)
        time.sleep(1.5)  # let the recorder drain its queues
        cpu1, wall1 = cpu_seconds(proc.pid), time.monotonic()
        rss = peak_rss_mb(proc.pid)
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        node.destroy_node()
        rclpy.try_shutdown()
    return {'rec_cpu': cpu1 - cpu0, 'window': wall1 - wall0, 'rss': rss, 'sent': sent, 'late_max': late_max}


def raw_writer_cpu(reader, messages: list, compression: str) -> float:
    """The limit: CPU time [s] mcap-python needs to write exactly these bytes (same chunk size and
    compression), no ROS."""
    from mcap.writer import Writer

    from coman_valve_ros.recording.writer import COMPRESSIONS

    buf = io.BytesIO()
    t_cpu = time.process_time()
    writer = Writer(buf, chunk_size=CHUNK_SIZE, compression=COMPRESSIONS[compression])
    writer.start(profile='ros2', library='bench')
    ids = {t: writer.register_channel(t, 'cdr', writer.register_schema(i.type_name, 'ros2msg',
                                                                       i.schema_text.encode()))
           for t, i in reader.result.topics.items()}
    for m in messages:
        writer.add_message(ids[m.topic], m.log_time, m.data, m.publish_time)
    writer.finish()
    return time.process_time() - t_cpu


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--duration', type=float, default=10.0, help='publishing time [s]')
    parser.add_argument('--compression', default='zstd', choices=['zstd', 'lz4', 'none'])
    parser.add_argument('--js-rate', type=float, default=500.0)
    parser.add_argument('--image-rate', type=float, default=10.0)
    parser.add_argument('--keep', action='store_true', help='keep the bag (default: deleted)')
    args = parser.parse_args()
    isolate_dds()

    from coman_valve_ros.recording import BagReader

    out = Path(tempfile.mkdtemp(prefix='bench_recorder_'))
    run = record(start_recorder(out, args.compression), args)
    sent = run['sent']
    reader = BagReader(out / 'bench')
    messages = list(reader.messages())
    recorded = {t: sum(1 for m in messages if m.topic == t) for t in sent}
    payload = sum(len(m.data) for m in messages)
    bag_bytes = (out / 'bench' / 'bench_0.mcap').stat().st_size
    raw_cpu = raw_writer_cpu(reader, messages, args.compression)
    rec_cpu, window = run['rec_cpu'], run['window']
    result = {
        'benchmark': 'recorder_node throughput',
        'duration_s': round(args.duration, 2),
        'compression': args.compression,
        'rates_hz': {names.JOINT_STATES: args.js_rate, names.CAMERA_COLOR: args.image_rate},
        'published': sent,
        'recorded': recorded,
        'lost': {t: sent[t] - recorded[t] for t in sent},
        'payload_MB': round(payload / 1e6, 2),
        'payload_MB_per_s': round(payload / 1e6 / args.duration, 2),
        'bag_file_MB': round(bag_bytes / 1e6, 2),
        'recorder_cpu_s': round(rec_cpu, 3),
        'recorder_cpu_percent_of_one_core': round(100.0 * rec_cpu / window, 1),
        'raw_mcap_writer_cpu_s': round(raw_cpu, 3),
        'raw_mcap_writer_MB_per_cpu_s': round(payload / 1e6 / raw_cpu, 1) if raw_cpu > 0 else None,
        'recorder_MB_per_cpu_s': round(payload / 1e6 / rec_cpu, 1) if rec_cpu > 0 else None,
        'cpu_ratio_to_raw_writer': round(rec_cpu / raw_cpu, 2) if raw_cpu > 0 else None,
        'recorder_peak_rss_MB': round(run['rss'], 1),
        'publisher_max_lateness_ms': round(run['late_max'] * 1e3, 2),
        'cpu_window_s': round(window, 2),
        'bag': str(out / 'bench') if args.keep else None,
    }
    if not args.keep:
        shutil.rmtree(out, ignore_errors=True)
    print(json.dumps(result, indent=2))

if __name__ == '__main__':
    main()
