"""console_node: the web pilot console (the paper's pilot interface) on a local web page.

Serves ``http://<host>:<port>/`` (:mod:`coman_valve_ros.console.server`; 127.0.0.1 by default) with a 3D view of
the robot (its URDF shapes at the measured joint positions), the depth camera's point cloud, the valve estimate
and the planned grasp points; the perception overlay; the manipulation, walking and impedance states with their
reasons; and Rotate's k_x_d / e_x over time (paper Fig. 7). Its buttons send the paper's ports: the switch
(start / stop), reach, grasp, rotate by an angle, release, disengage, ApproachValve and flatWalk, each checked
(:mod:`coman_valve_ros.console.commands`) and taken only from the console's own page
(:mod:`coman_valve_ros.console.access`: Origin and a per-start token).

The page is refreshed at ``update_rate`` (wall clock: a person watches it, whatever the sim's speed); the cloud
and the overlay at ``cloud_rate``; while no page is open, nothing is built. Commands arrive on the web server's
threads and are published on this node's executor (within ``COMMAND_POLL_PERIOD``), so the page gets an answer once
the command is on its topic.
"""
from __future__ import annotations

import base64
import math
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from coman_valve_msgs.action import ApproachValve
from coman_valve_msgs.msg import (FlatWalkCommand, ImpedanceState, ManipulationCommand, ManipulationState,
                                  ValveData, WalkingState)
from rclpy.action import ActionClient
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import String

from coman_valve_ros import names
from coman_valve_ros.console import scene
from coman_valve_ros.console.commands import ConsoleAction
from coman_valve_ros.console.server import ConsoleServer
from coman_valve_ros.model import coman_urdf_path
from coman_valve_ros.nodes.frames import pose_matrix
from coman_valve_ros.nodes.common import LatestMessage, declare_specs, prefer_sim_time, run_node
from coman_valve_ros.nodes.qos import COMMANDS, ESTIMATES, LATCHED, LATEST, STATES
from coman_valve_ros.params import ParamSpec
from coman_valve_ros.perception.ros_image import image_to_depth, image_to_rgb
from coman_valve_ros.robot_state.urdf_tree import RobotTree, link_poses, parse_visuals

PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec('host', '127.0.0.1', 'address the console listens on (0.0.0.0: every interface)', read_only=True),
    ParamSpec('port', 8080, 'TCP port of the console (0: any free port, logged)', range=(0, 65535), read_only=True),
    ParamSpec('extra_origins', ('',), "origins besides http://<host>:<port> allowed to command, e.g. "
              "'http://robot-pc:8080' ('' entries ignored)", read_only=True),
    ParamSpec('update_rate', 10.0, 'page refresh rate of the state and the 3D view', 'Hz wall', (0.5, 60.0),
              read_only=True),
    ParamSpec('cloud_rate', 2.0, 'point cloud and camera overlay rate', 'Hz wall', (0.1, 30.0), read_only=True),
    ParamSpec('cloud_stride', 6, 'every n-th depth pixel in each direction goes into the cloud', range=(1, 64)),
    ParamSpec('cloud_max_range', 3.0, 'depth returns beyond this are left out of the cloud', 'm', (0.1, 20.0)),
    ParamSpec('command_timeout', 2.0, 'longest wait for the executor to publish a command', 's wall', (0.1, 30.0)),
)
COMMAND_POLL_PERIOD = 0.02      # [s wall] the executor takes the web page's commands this often



@dataclass
class _Pending:
    """A command from the page on its way to the executor; ``withdrawn`` once its page stopped waiting."""

    action: ConsoleAction
    answer: dict[str, Any] = field(default_factory=dict)
    done: threading.Event = field(default_factory=threading.Event)
    lock: threading.Lock = field(default_factory=threading.Lock)
    withdrawn: bool = False


class ConsoleNode(Node):
    """Web page <-> the pilot's topics, services and action (see module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('console_node', **kwargs)
        prefer_sim_time(self)
        self.values = declare_specs(self, PARAMETERS)
        urdf = Path(coman_urdf_path()).read_text()
        self.tree, self._visuals = RobotTree(urdf), parse_visuals(urdf)
        self._switch = self.create_publisher(String, names.MANIPULATION_SWITCH, COMMANDS)
        self._command = self.create_publisher(ManipulationCommand, names.MANIPULATION_COMMAND, COMMANDS)
        self._walk = self.create_publisher(FlatWalkCommand, names.WALK_COMMAND, COMMANDS)
        self._approach = ActionClient(self, ApproachValve, names.WALK_APPROACH_VALVE)
        self._approach_text = ''
        self._latest: dict[str, Any] = {}
        for key, msg_type, topic, qos in (('manipulation', ManipulationState, names.MANIPULATION_STATE, STATES),
                                          ('walking', WalkingState, names.WALK_STATE, STATES),
                                          ('fault', String, names.IMPEDANCE_FAULT, LATCHED),
                                          ('valve', ValveData, names.VALVE_DATA, ESTIMATES)):
            self.create_subscription(msg_type, topic, lambda m, k=key: self._latest.__setitem__(k, m), qos)
        self._readers = {
            'joints': LatestMessage(self, JointState, names.JOINT_STATES, LATEST),
            'impedance': LatestMessage(self, ImpedanceState, names.IMPEDANCE_STATE, LATEST),
            'depth': LatestMessage(self, Image, names.CAMERA_DEPTH, LATEST),
            'color': LatestMessage(self, Image, names.CAMERA_COLOR, LATEST),
            'info': LatestMessage(self, CameraInfo, names.CAMERA_INFO, LATEST),
            'overlay': LatestMessage(self, Image, names.PERCEPTION_OVERLAY, LATEST)}
        self._next_id = 1
        self.build_ms: deque[float] = deque(maxlen=1000)     # [ms wall] to build each state update (benchmark)
        self._pending: queue.Queue[_Pending] = queue.Queue()
        self.server = ConsoleServer(str(self.values['host']), int(self.values['port']), self._on_command,
                                    tuple(o for o in self.values['extra_origins'] if o),
                                    log=lambda m: self.get_logger().warning(m, throttle_duration_sec=2.0))
        if not self.server.access.loopback_only:
            self.get_logger().warning(
                f'console bound to {self.values["host"]}: any program that reaches port {self.server.port} can read '
                'the page and send commands (Origin and token keep out web pages, not programs); bind to 127.0.0.1 '
                'and tunnel the port (ssh -L) for remote piloting')
        self.server.publish('model', scene.model(self._visuals))
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / float(self.values['update_rate']), self._publish_state, clock=wall)
        self.create_timer(1.0 / float(self.values['cloud_rate']), self._publish_camera, clock=wall)
        # Commands from the web threads are published here, on the executor. (A guard condition would wake it at
        # once, but the EventsExecutor run_node spins does not take guard conditions.)
        self.create_timer(COMMAND_POLL_PERIOD, self._run_pending, clock=wall)
        self.get_logger().info(f'console_node up: open {self.server.url} (commands only from that page)')

    # --- commands: web thread -> executor ---------------------------------------------------------------
    def _on_command(self, action: ConsoleAction) -> dict[str, Any]:
        """Called on a web server thread: queue ``action`` for the executor and wait for it to be published. One
        that waited too long is withdrawn, so that the page's "not sent" stays true (no late duplicate)."""
        item = _Pending(action)
        self._pending.put(item)
        if not item.done.wait(float(self.values['command_timeout'])):
            with item.lock:
                if not item.done.is_set():
                    item.withdrawn = True
                    return {'ok': False, 'message': f'{action.describe()}: not sent (console_node busy); try again'}
        return item.answer

    def _run_pending(self) -> None:
        while True:
            try:
                item = self._pending.get_nowait()
            except queue.Empty:
                return
            with item.lock:
                if item.withdrawn:
                    continue
                try:
                    item.answer.update(self._send(item.action))
                except Exception as exc:  # noqa: BLE001 - the page gets an answer whatever happened; node stays up
                    item.answer.update(ok=False, message=f'{item.action.describe()}: not sent: {exc}')
                item.done.set()

    def _send(self, action: ConsoleAction) -> dict[str, Any]:
        stamp = self.get_clock().now().to_msg()
        if action.kind == 'switch':
            self._switch.publish(String(data=action.word))
        elif action.kind == 'command':
            cid, self._next_id = self._next_id, self._next_id % 0xFFFFFFFF + 1
            msg = ManipulationCommand(command=action.word, angle=float(action.angle), command_id=cid)
            msg.header.stamp = stamp
            self._command.publish(msg)
            return {'ok': True, 'command_id': cid, 'message': f'{action.describe()}: sent (id {cid})'}
        elif action.kind == 'walk':
            msg = FlatWalkCommand(forward=action.forward, lateral=action.lateral, rotate=action.turn)
            msg.header.stamp, msg.header.frame_id = stamp, names.FRAME_BASE
            self._walk.publish(msg)
        else:
            if not self._approach.server_is_ready():
                return {'ok': False, 'message': 'approach: walking_node is not there (no ApproachValve server)'}
            goal = ApproachValve.Goal(rotation_angle=float(action.angle))
            future = self._approach.send_goal_async(goal, feedback_callback=self._on_approach_feedback)
            future.add_done_callback(self._on_approach_goal)
            self._approach_text = 'goal sent'
        return {'ok': True, 'message': f'{action.describe()}: sent'}

    def _on_approach_feedback(self, fb: Any) -> None:
        f = fb.feedback
        self._approach_text = (f'{f.phase}: {f.distance_to_stance:.2f} m, {math.degrees(f.heading_to_stance):.1f} '
                               f'deg to the stance, {f.steps_taken} steps')

    def _on_approach_goal(self, future: Any) -> None:
        try:
            handle = future.result()
        except Exception as exc:  # noqa: BLE001 - a failed goal request is shown, never raised into the executor
            self._approach_text = f'goal not sent: {exc}'
            return
        if not handle.accepted:
            self._approach_text = 'goal rejected by walking_node'
            return
        handle.get_result_async().add_done_callback(self._on_approach_result)

    def _on_approach_result(self, future: Any) -> None:
        try:
            result = future.result().result
        except Exception as exc:  # noqa: BLE001 - shown on the page, never raised into the executor
            self._approach_text = f'no result: {exc}'
            return
        self._approach_text = f'{"done" if result.success else "failed"}: {result.message}'

    # --- the page's data --------------------------------------------------------------------------------
    def _take(self, key: str) -> Any:
        msg = self._readers[key].take()
        if msg is not None:
            self._latest[key] = msg
        return self._latest.get(key)

    def _links(self) -> dict[str, np.ndarray]:
        js = self._take('joints')
        q = dict(zip(js.name, js.position)) if js is not None and len(js.name) == len(js.position) else {}
        return link_poses(self.tree, q)

    def _publish_state(self) -> None:
        if not self.server.watched:
            return                     # nobody watching: nothing built (the page gets the next tick's)
        started = time.perf_counter()
        links = self._links()
        T_torso = links.get(names.FRAME_TORSO, np.eye(4))
        state: dict[str, Any] = {'t': self.get_clock().now().nanoseconds * 1e-9,
                                 'links': {k: scene.pose12(T) for k, T in links.items()},
                                 'approach': self._approach_text}
        m, w, imp = self._latest.get('manipulation'), self._latest.get('walking'), self._take('impedance')
        if m is not None:
            state['manipulation'] = {
                'state': m.state, 'enabled': m.enabled, 'reason': m.reason, 'last_command': m.last_command,
                'accepted': m.last_command_accepted, 'angle_turned_deg': math.degrees(m.angle_turned),
                'angle_measured_deg': math.degrees(m.angle_turned_measured), 'cycles': m.cycles,
                'rotate_angle_deg': math.degrees(m.rotate_angle), 'progress_deg': math.degrees(m.rotate_progress)}
            state['grasp'] = [np.round((T_torso @ [p.position.x, p.position.y, p.position.z, 1.0])[:3], 4).tolist()
                              for p in m.grasp_poses]
        if w is not None:
            state['walking'] = {'state': w.state, 'reason': w.reason}
        fault = self._latest.get('fault')
        if imp is not None:
            state['impedance'] = {'phase': imp.phase, 'k_x_d': imp.k_x_d, 'e_x': imp.e_x, 'adapting': imp.adapting,
                                  'fault': fault.data if fault is not None else '',
                                  # translational diagonal, desired and realized [N/m], in each arm's frame_id
                                  'stiffness': {s: {'frame': getattr(imp, s).frame_id,
                                                    'desired': [round(getattr(imp, s).desired_stiffness[i], 1)
                                                                for i in (0, 7, 14)],
                                                    'realized': [round(getattr(imp, s).realized_stiffness[i], 1)
                                                                 for i in (0, 7, 14)]} for s in ('left', 'right')}}
        valve = self._latest.get('valve')
        if valve is not None and valve.confirmed:
            T = T_torso @ pose_matrix(valve.center)
            state['valve'] = scene.valve_json(T[:3, 3], T[:3, :3], valve.radius, valve.detections == 0)
        self.server.publish('state', state)
        self.build_ms.append((time.perf_counter() - started) * 1000.0)

    def _publish_camera(self) -> None:
        if not self.server.watched:
            return
        depth, info, color = self._take('depth'), self._take('info'), self._take('color')
        if depth is not None and info is not None:
            try:
                d = image_to_depth(depth)
                rgb = (image_to_rgb(color) if color is not None and (color.width, color.height) ==
                       (depth.width, depth.height) else None)
                T_cam = self._links().get(names.FRAME_CAMERA)
                if T_cam is not None:
                    pts, cols = scene.depth_cloud(d, info.k[0], info.k[4], info.k[2], info.k[5], T_cam,
                                                  int(self.values['cloud_stride']),
                                                  float(self.values['cloud_max_range']), rgb)
                    self.server.publish('cloud', scene.cloud_json(pts, cols))
            except Exception as exc:  # noqa: BLE001 - a bad frame costs one cloud, never the node
                self.get_logger().warning(f'point cloud: {exc}', throttle_duration_sec=10.0)
        overlay = self._readers['overlay'].take()
        if overlay is not None:
            try:
                ok, jpg = cv2.imencode('.jpg', cv2.cvtColor(image_to_rgb(overlay), cv2.COLOR_RGB2BGR),
                                       [cv2.IMWRITE_JPEG_QUALITY, 80])
                if ok:
                    self.server.publish('overlay', {'jpeg': 'data:image/jpeg;base64,' +
                                                    base64.b64encode(jpg.tobytes()).decode()})
            except Exception as exc:  # noqa: BLE001 - a bad overlay costs one picture, never the node
                self.get_logger().warning(f'overlay: {exc}', throttle_duration_sec=10.0)

    def destroy_node(self) -> None:
        self.server.close()
        for reader in self._readers.values():
            reader.destroy()
        self._approach.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(ConsoleNode, args)


if __name__ == '__main__':
    main()
