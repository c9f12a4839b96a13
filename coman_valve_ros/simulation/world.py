"""The simulated world: COMAN-like robot + valve + sensors in PyBullet (pure, no rclpy).

Step it directly (benchmarks, pure tests) or through ``sim_node``::

    from coman_valve_ros.simulation.world import ComanWorld, WorldConfig, ResetOptions
    world = ComanWorld(WorldConfig())          # DIRECT PyBullet client, default world built
    world.set_command(cmd)                     # ImpedanceCommand; raises CommandRejected
    world.set_hands(0.9, 0.9, 0.0)             # SoftHand closures [0..1], grip force [N]
    world.step(5)                              # 5 physics steps (1 kHz)
    s = world.joint_state()                    # names, q [rad], qd [rad/s], effort [Nm]

Design choices (measured, see sim/README.md):
  * Robot base: PyBullet fixed base, moved kinematically (resetBasePositionAndOrientation) by the
    walker. Every robot joint is torque-driven (velocity motors disabled): waist, arms and neck by the
    joint impedance law, the legs by a stiff PD toward the gait animation (kinematic legs, issue 3),
    the fingers by the SoftHand's elastic synergy coupling.
  * Gravity term g(q): PyBullet's calculateInverseDynamics(q, 0, 0) every physics step (~7 us).
  * One getJointStates and one setJointMotorControlArray(TORQUE_CONTROL) per physics step.
  * F/T sensors: reaction of the fixed joints ``*_ft_sensor_joint``, negated so that the wrench is the
    one the hand (its weight included) and the environment exert ON the sensor, in the sensor frame.
"""
from __future__ import annotations

import copy
import math
import tempfile
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as pb

from .. import names
from .camera import CameraParams, Intrinsics, depth_from_zbuffer, intrinsics, projection_matrix, \
    sensor_depth, view_matrix
from .impedance import ClampReport, ImpedanceCommand, JointBounds, JointImpedanceController
from ..model import coman_urdf_path
from .softhand import FINGER_JOINT_SUFFIXES, HandParams, SoftHand
from ..core.rotations import matrix_to_quaternion, quaternion_to_matrix
from .scene import SceneSpec, scene_light, scene_primitives, wall_frame
from .valve import ValveParams, facing_rotation, write_valve_urdf
from .walker import BaseWalker, StepEvent, WalkerLimits

GRAVITY = 9.81
STAND_BASE_HEIGHT = 0.5168       # [m] waist height with straight legs (0.1024 + 0.1234 + 0.201 + 0.09)
GROUND_RGBA = (0.62, 0.62, 0.58, 1.0)
TORQUE_JOINTS = (*names.WAIST_JOINTS, *names.LEFT_ARM_JOINTS, *names.RIGHT_ARM_JOINTS, *names.NECK_JOINTS)
LEG_JOINTS = (*names.LEFT_LEG_JOINTS, *names.RIGHT_LEG_JOINTS)
#: |x|, |y| of a robot start or valve position a ResetWorld may ask for [m] (also the robot_start and valve
#: parameters' range): farther out the renderer's float32 view matrix loses centimetres (64 m at 1e9 m)
WORLD_HALF_SIZE = 50.0


def _suffix(joint: str) -> str:
    """Group key of a joint for per-joint settings: arm/leg joints lose their L/R prefix."""
    if joint[:1] in 'LR' and (joint[1:] in names.ARM_JOINT_SUFFIXES or joint[1:] in names.LEG_JOINT_SUFFIXES):
        return joint[1:]
    return joint


# Per-group defaults. Bounds keep the explicit 1 kHz impedance stable with the URDF's rotor inertias.
DEFAULT_K_MAX = {'WaistLat': 1500.0, 'WaistSag': 1500.0, 'WaistYaw': 1500.0, 'ShSag': 1000.0,
                 'ShLat': 1000.0, 'ShYaw': 600.0, 'Elbj': 600.0, 'ForearmPlate': 300.0, 'Wrj1': 300.0,
                 'Wrj2': 300.0, 'NeckYawj': 100.0, 'NeckPitchj': 100.0}
DEFAULT_D_MAX = {'WaistLat': 40.0, 'WaistSag': 40.0, 'WaistYaw': 40.0, 'ShSag': 20.0, 'ShLat': 20.0,
                 'ShYaw': 12.0, 'Elbj': 12.0, 'ForearmPlate': 5.0, 'Wrj1': 5.0, 'Wrj2': 5.0,
                 'NeckYawj': 2.0, 'NeckPitchj': 2.0}
DEFAULT_K = {'WaistLat': 800.0, 'WaistSag': 800.0, 'WaistYaw': 800.0, 'ShSag': 200.0, 'ShLat': 200.0,
             'ShYaw': 150.0, 'Elbj': 150.0, 'ForearmPlate': 60.0, 'Wrj1': 60.0, 'Wrj2': 60.0,
             'NeckYawj': 20.0, 'NeckPitchj': 20.0}
DEFAULT_D = {'WaistLat': 15.0, 'WaistSag': 15.0, 'WaistYaw': 15.0, 'ShSag': 4.0, 'ShLat': 4.0,
             'ShYaw': 3.0, 'Elbj': 3.0, 'ForearmPlate': 1.0, 'Wrj1': 1.0, 'Wrj2': 1.0,
             'NeckYawj': 0.5, 'NeckPitchj': 0.5}
# Initial posture [rad]: arms down, elbows a little bent: hands clear of a valve walked up to (config/sim.yaml).
DEFAULT_POSTURE = {'LShSag': 0.0, 'LShLat': 0.15, 'LShYaw': 0.0, 'LElbj': -0.5, 'LForearmPlate': 0.0,
                   'LWrj1': 0.0, 'LWrj2': 0.0,
                   'RShSag': 0.0, 'RShLat': -0.15, 'RShYaw': 0.0, 'RElbj': -0.5, 'RForearmPlate': 0.0,
                   'RWrj1': 0.0, 'RWrj2': 0.0}


@dataclass
class WorldConfig:
    """Everything needed to build the world. Units: [s], [m], [rad], [Nm/rad], [Nm s/rad]."""

    physics_hz: float = 1000.0
    gui: bool = False
    urdf_path: str = ''                                  # '' = coman_urdf_path()
    solver_iterations: int = 50
    k_min: float = 0.0                                   # global lower stiffness bound
    d_min: float = 0.0                                   # global lower damping bound
    k_max: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_K_MAX))
    d_max: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_D_MAX))
    k_default: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_K))
    d_default: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_D))
    posture: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_POSTURE))
    valve: ValveParams | None = field(default_factory=ValveParams)
    camera: CameraParams = field(default_factory=CameraParams)
    hand: HandParams = field(default_factory=HandParams)
    walker: WalkerLimits = field(default_factory=WalkerLimits)
    robot_start: tuple[float, float, float] = (0.0, 0.0, 0.0)   # x, y [m], yaw [rad] in world
    seed: int = 0
    leg_stiffness: float = 2000.0                       # [Nm/rad] stiff PD tracking the gait (legs)
    leg_damping: float = 15.0                           # [Nm s/rad]


@dataclass
class ResetOptions:
    """World rebuild options; ``valve=None`` means no valve."""

    robot_start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    valve: ValveParams | None = field(default_factory=ValveParams)
    seed: int = 0
    scene: SceneSpec = field(default_factory=SceneSpec)

    def describe(self) -> str:
        """One line for the log and the ResetWorld answer."""
        valve = (f'valve r={self.valve.radius:.3f} m ({self.valve.material}) at '
                 f'{tuple(round(x, 3) for x in self.valve.position)}' if self.valve else 'no valve')
        scene = ('' if self.scene.scene == 'open' else
                 f', scene {self.scene.scene} (clutter seed {self.scene.clutter_seed})')
        return f'{valve}, robot at {self.robot_start}, seed {self.seed}{scene}'


@dataclass
class JointStateSample:
    names: tuple[str, ...]
    position: np.ndarray        # [rad] (synergies [0..1])
    velocity: np.ndarray        # [rad/s]
    effort: np.ndarray          # [Nm] applied (impedance torque / motor torque); synergy: grip force [N]


@dataclass
class CameraFrame:
    rgb: np.ndarray             # (h, w, 3) uint8
    depth: np.ndarray           # (h, w) float32 [m], NaN = no return
    intrinsics: Intrinsics
    position: np.ndarray        # optical frame origin in world [m]
    rotation: np.ndarray        # world<-optical


@dataclass
class ImuSample:
    orientation: np.ndarray     # quaternion x, y, z, w (world<-base)
    angular_velocity: np.ndarray   # [rad/s] base frame
    linear_acceleration: np.ndarray  # [m/s^2] specific force in the base frame (+9.81 z at rest)


class _Valve:
    """The valve body in the world and its joint dynamics (see valve.py)."""

    def __init__(self, cid: int, params: ValveParams, folder: str, dt: float) -> None:
        params.validate()
        self.dt = dt        # set_dynamics below checks the dynamics' stability for it
        self.cid = cid
        self.params = copy.deepcopy(params)     # runtime changes must not leak into the caller's defaults
        self.position = np.asarray(params.position, dtype=float)
        self.rotation = np.asarray(params.rotation, dtype=float)
        quat = matrix_to_quaternion(self.rotation)
        self.body = pb.loadURDF(write_valve_urdf(params, folder), self.position.tolist(), quat,
                                useFixedBase=True, physicsClientId=cid)
        pb.changeDynamics(self.body, 0, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                          lateralFriction=1.0, physicsClientId=cid)
        self.set_dynamics(params.friction_torque, params.spring_stiffness, params.viscous_damping)
        self.angle = 0.0
        self.velocity = 0.0
        self.applied_torque = 0.0

    def set_dynamics(self, friction: float, spring: float, damping: float) -> None:
        """Negative values keep the current one. [Nm], [Nm/rad], [Nm s/rad]."""
        p = copy.deepcopy(self.params)       # checked before it takes effect: a refusal changes nothing
        if friction >= 0.0:
            p.friction_torque = friction
        if spring >= 0.0:
            p.spring_stiffness = spring
        if damping >= 0.0:
            p.viscous_damping = damping
        p.validate()
        p.check_stable(self.dt)
        self.params = p
        # Coulomb friction = velocity motor to zero with bounded force.
        pb.setJointMotorControl2(self.body, 0, pb.VELOCITY_CONTROL, targetVelocity=0.0,
                                 force=p.friction_torque, physicsClientId=self.cid)

    def apply(self) -> None:
        self.angle, self.velocity = pb.getJointState(self.body, 0, physicsClientId=self.cid)[:2]
        tau = -self.params.spring_stiffness * self.angle - self.params.viscous_damping * self.velocity
        self.applied_torque = tau
        if tau != 0.0:
            pb.setJointMotorControl2(self.body, 0, pb.TORQUE_CONTROL, force=tau, physicsClientId=self.cid)

    def wheel_com_pose(self) -> tuple[np.ndarray, np.ndarray]:
        ls = pb.getLinkState(self.body, 0, computeForwardKinematics=True, physicsClientId=self.cid)
        return np.array(ls[0]), quaternion_to_matrix(*ls[1])

    def quaternion(self) -> list[float]:
        return list(matrix_to_quaternion(self.rotation))


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


class ComanWorld:
    """PyBullet world with the robot, an optional valve, sensors and the joint impedance controller."""

    def __init__(self, config: WorldConfig | None = None) -> None:
        self.config = config or WorldConfig()
        self.config.camera.validate()
        self.dt = 1.0 / self.config.physics_hz
        self.cid = pb.connect(pb.GUI if self.config.gui else pb.DIRECT)
        self._tmp = tempfile.TemporaryDirectory(prefix='coman_valve_')
        self.time = 0.0          # [s] sim time, monotonic across resets
        self.steps = 0
        self.events: list[str] = []          # human-readable log lines (grasp made/lost, ...)
        self.step_events: list[StepEvent] = []
        self.controller: JointImpedanceController | None = None
        self.hands: dict[str, SoftHand] = {}
        self.valve: _Valve | None = None
        self.walker = BaseWalker(self.config.walker)
        self.rng = np.random.default_rng(self.config.seed)
        self._ext_forces: dict[str, tuple[int, list[float], np.ndarray]] = {}
        self.reset(ResetOptions(self.config.robot_start, self.config.valve, self.config.seed))

    # ------------------------------------------------------------------------------------- build
    def reset(self, opts: ResetOptions) -> None:
        """Rebuild the world from scratch (bit-identical given the same options and inputs). A valve that
        cannot be simulated raises ValveConfigError before anything changes."""
        if opts.valve is not None:
            opts.valve.validate()
            opts.valve.check_stable(self.dt)
        c = self.config
        cid = self.cid
        for h in self.hands.values():
            h.forget()
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0, 0, -GRAVITY, physicsClientId=cid)
        pb.setTimeStep(self.dt, physicsClientId=cid)
        pb.setPhysicsEngineParameter(numSolverIterations=c.solver_iterations, deterministicOverlappingPairs=1,
                                     physicsClientId=cid)
        if c.gui:
            pb.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0, physicsClientId=cid)
        ground_col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[20, 20, 0.01], physicsClientId=cid)
        ground_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[20, 20, 0.01], rgbaColor=GROUND_RGBA,
                                          physicsClientId=cid)
        self.ground = pb.createMultiBody(0, ground_col, ground_vis, [0, 0, -0.01], physicsClientId=cid)
        self.set_ground_visible(c.camera.render_ground)
        x, y, yaw = opts.robot_start
        self.walker.reset((x, y, yaw))
        self.robot = pb.loadURDF(c.urdf_path or coman_urdf_path(), [x, y, STAND_BASE_HEIGHT], yaw_quat(yaw),
                                 useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        self._index_robot()
        self._init_robot_state()
        self.valve = _Valve(cid, opts.valve, self._tmp.name, self.dt) if opts.valve is not None else None
        self._build_scene(opts)
        self.rng = np.random.default_rng(opts.seed)
        self.events.clear()
        self.step_events.clear()
        self._ext_forces.clear()
        if self.valve is not None:
            pb.performCollisionDetection(physicsClientId=cid)
            hits = pb.getContactPoints(self.robot, self.valve.body, physicsClientId=cid)
            if hits:   # tests placing the valve: tell why the arm jumps at the first step
                links = sorted({self._link_name(h[3]) for h in hits})
                self.events.append(f'warning: the valve intersects the robot at reset (links {links})')

    def _build_scene(self, opts: ResetOptions) -> None:
        """The static bodies of the scene around the valve (simulation/scene.py) and the renderer's lamp."""
        self.light = None
        self.scene_bodies: list[int] = []
        self.scene_parts: list[str] = []          # what each body is (Primitive.what)
        if self.valve is None or not opts.scene.on_wall:
            return
        cid = self.cid
        self.light = scene_light(opts.scene, wall_frame(self.valve.position, self.valve.rotation)[2])
        for prim in scene_primitives(opts.scene, self.valve.position, self.valve.rotation, self.valve.params.radius):
            if prim.shape == 'box':
                half = [0.5 * s for s in prim.size]
                col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
                vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=prim.rgba, physicsClientId=cid)
            else:
                r, h = prim.size
                col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=h, physicsClientId=cid)
                vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=r, length=h, rgbaColor=prim.rgba,
                                           physicsClientId=cid)
            body = pb.createMultiBody(0, col, vis, prim.position.tolist(), list(matrix_to_quaternion(prim.rotation)),
                                      physicsClientId=cid)
            self.scene_bodies.append(body)
            self.scene_parts.append(prim.what)

    def _index_robot(self) -> None:
        cid, r = self.cid, self.robot
        self.joint_index: dict[str, int] = {}
        self.link_index: dict[str, int] = {}
        self.effort_limit: dict[str, float] = {}
        self.limits: dict[str, tuple[float, float]] = {}
        for i in range(pb.getNumJoints(r, physicsClientId=cid)):
            info = pb.getJointInfo(r, i, physicsClientId=cid)
            jn, ln = info[1].decode(), info[12].decode()
            self.link_index[ln] = i
            self.joint_index[jn] = i
            if info[2] == pb.JOINT_REVOLUTE:
                self.effort_limit[jn] = info[10]
                self.limits[jn] = (info[8], info[9])
        self.rev_joints = [n for n, i in sorted(self.joint_index.items(), key=lambda kv: kv[1])
                           if n in self.limits]
        self.rev_ids = [self.joint_index[n] for n in self.rev_joints]
        pos = {n: k for k, n in enumerate(self.rev_joints)}
        self.tq_ids = [self.joint_index[n] for n in TORQUE_JOINTS]
        self.tq_sel = np.array([pos[n] for n in TORQUE_JOINTS])
        self.leg_ids = [self.joint_index[n] for n in LEG_JOINTS]
        self.leg_sel = np.array([pos[n] for n in LEG_JOINTS])
        self.rev_effort = np.array([self.effort_limit[n] for n in self.rev_joints])
        self._vel_all = np.array([pb.getJointInfo(r, i, physicsClientId=cid)[11] for i in self.rev_ids])
        self.robot_sel = np.array([pos[n] for n in names.ROBOT_JOINTS])
        self.finger_sel = {s: np.array([pos[P + f] for f in FINGER_JOINT_SUFFIXES])
                           for s, P in (('left', 'L'), ('right', 'R'))}
        self.ft_ids = {s: self.joint_index[f'{P}_ft_sensor_joint'] for s, P in (('left', 'L'), ('right', 'R'))}
        # the F/T child link's COM in its frame [m], as floats for wrench() at 1 kHz
        self.ft_com = {s: tuple(float(v) for v in pb.getDynamicsInfo(r, self.ft_ids[s], physicsClientId=cid)[3])
                       for s in self.ft_ids}
        # joint_state() reads the revolute joints and both F/T joints in one PyBullet call (wrench() then
        # reuses the reaction forces while no physics step ran since)
        self._state_ids = [*self.rev_ids, self.ft_ids['left'], self.ft_ids['right']]
        self._js_names = (*names.ROBOT_JOINTS, names.HAND_SYNERGY_JOINTS['left'], names.HAND_SYNERGY_JOINTS['right'])
        self.camera_link = self.link_index[names.FRAME_CAMERA]
        # Upper body = every link whose chain passes through the torso (for the walking pseudo-forces).
        parent = {i: pb.getJointInfo(r, i, physicsClientId=cid)[16]
                  for i in range(pb.getNumJoints(r, physicsClientId=cid))}
        torso = self.link_index[names.FRAME_TORSO]

        def above_torso(i: int) -> bool:
            while i != -1:
                if i == torso:
                    return True
                i = parent[i]
            return False
        self._upper_links = [i for i in parent if above_torso(i)]
        self._upper_masses = np.array([pb.getDynamicsInfo(r, i, physicsClientId=cid)[0] for i in self._upper_links])
        self._zeros = [0.0] * len(self.rev_ids)

    def _init_robot_state(self) -> None:
        c, cid, r = self.config, self.cid, self.robot
        self._states_read = None      # the joints are reset below: nothing read before holds
        self._ft_read: tuple[int, dict[str, tuple]] | None = None   # (step, side -> F/T reaction) of joint_state()
        q0 = np.array([c.posture.get(n, 0.0) for n in TORQUE_JOINTS])
        for n, q in zip(TORQUE_JOINTS, q0):
            pb.resetJointState(r, self.joint_index[n], float(q), 0.0, physicsClientId=cid)
        # Every robot joint is torque-driven: PyBullet's default velocity motors must be disabled (they
        # would also cost ~90 us per step as solver rows).
        pb.setJointMotorControlArray(r, self.rev_ids, pb.VELOCITY_CONTROL, forces=[0.0] * len(self.rev_ids),
                                     physicsClientId=cid)
        for n in LEG_JOINTS:
            pb.resetJointState(r, self.joint_index[n], 0.0, 0.0, physicsClientId=cid)
        for ln in self.link_index.values():     # the legs are kinematic: no foot-ground contact forces
            pb.setCollisionFilterPair(r, self.ground, ln, -1, 0, physicsClientId=cid)
        pb.setCollisionFilterPair(r, self.ground, -1, -1, 0, physicsClientId=cid)
        for s in self.ft_ids.values():
            pb.enableJointForceTorqueSensor(r, s, True, physicsClientId=cid)
        bounds = JointBounds(
            k_min=np.full(len(TORQUE_JOINTS), c.k_min), d_min=np.full(len(TORQUE_JOINTS), c.d_min),
            k_max=np.array([c.k_max[_suffix(n)] for n in TORQUE_JOINTS]),
            d_max=np.array([c.d_max[_suffix(n)] for n in TORQUE_JOINTS]),
            effort=np.array([self.effort_limit[n] for n in TORQUE_JOINTS]),
            q_min=np.array([self.limits[n][0] for n in TORQUE_JOINTS]),
            q_max=np.array([self.limits[n][1] for n in TORQUE_JOINTS]))
        self.controller = JointImpedanceController(
            TORQUE_JOINTS, bounds, q0, np.array([c.k_default[_suffix(n)] for n in TORQUE_JOINTS]),
            np.array([c.d_default[_suffix(n)] for n in TORQUE_JOINTS]), accepted_names=LEG_JOINTS)
        self.hands = {}
        for side, P in (('left', 'L'), ('right', 'R')):
            self.hands[side] = SoftHand(pb, cid, r, side, self.link_index[f'{side}_hand'],
                                        [self.joint_index[P + f] for f in FINGER_JOINT_SUFFIXES], c.hand)
            self.hands[side].reset_fingers(
                lambda j, q: pb.resetJointState(r, j, q, 0.0, physicsClientId=cid))
        nj = len(self.rev_ids)
        self._tau_all = np.zeros(nj)
        # The fused law's set-points and gains of all joints, rows in the controller's command_state order (views,
        # never rebound: the controller's joints are copied in with one assignment, _sync_controller)
        self._cmd_all = np.zeros((5, nj))
        self._qref_all, self._qdref_all, self._k_all, self._d_all, self._ff_all = self._cmd_all
        self._lim_all = self.rev_effort.copy()
        self._sync_gains()

    def _sync_controller(self) -> None:
        """Copy the controller's set-points and gains into the fused 39-joint arrays."""
        self._cmd_all[:, self.tq_sel] = self.controller.command_state

    def _sync_gains(self) -> None:
        """Copy the set-points of the controller, the legs and the hands into the fused 39-joint arrays."""
        self._sync_controller()
        c = self.config
        ls = self.leg_sel
        self._k_all[ls], self._d_all[ls], self._qdref_all[ls], self._ff_all[ls] = \
            c.leg_stiffness, c.leg_damping, 0.0, 0.0
        for side, h in self.hands.items():
            fs = self.finger_sel[side]
            tau_max = min(h.grip_force * h.params.finger_lever, float(np.min(self.rev_effort[fs])))
            self._k_all[fs] = tau_max / h.params.elastic_span
            self._d_all[fs] = h.params.finger_damping
            self._qref_all[fs] = h.finger_targets()
            self._qdref_all[fs], self._ff_all[fs] = 0.0, 0.0
            self._lim_all[fs] = tau_max

    # ----------------------------------------------------------------------------------- inputs
    def set_command(self, cmd: ImpedanceCommand) -> ClampReport:
        """Take over a joint impedance command (raises CommandRejected, keeping the last good one)."""
        rep = self.controller.apply(cmd)
        self._sync_controller()     # only the controller's joints changed (legs and hands keep their entries)
        return rep

    def hold_compliant(self, k_hold: float, d_hold: float, mask: np.ndarray | None = None) -> np.ndarray:
        """Controller watchdog: hold the commanded impedance joints (or ``mask``, TORQUE_JOINTS order) where
        they are measured now, compliantly (see JointImpedanceController.compliant_hold; gravity stays
        compensated). The SoftHands keep their closure. Returns the measured q [rad] (TORQUE_JOINTS order)."""
        st = pb.getJointStates(self.robot, self.tq_ids, physicsClientId=self.cid)
        q = np.array([s[0] for s in st])
        self.controller.compliant_hold(q, k_hold, d_hold, mask)
        self._sync_gains()
        return q

    def set_hands(self, left: float, right: float, max_grip_force: float = 0.0) -> None:
        """SoftHand closure set-points [0..1] and grip force bound [N] (<= 0: default)."""
        for side, v in (('left', left), ('right', right)):
            if not math.isfinite(v):
                raise ValueError(f'{side} closure is not finite')
        if not math.isfinite(max_grip_force):
            raise ValueError('max_grip_force is not finite')
        self.hands['left'].set_command(left, max_grip_force)
        self.hands['right'].set_command(right, max_grip_force)
        self._sync_gains()

    def request_step(self, step_id: int, forward: float, lateral: float, rotate: float, duration: float,
                     stop: bool = False) -> list[StepEvent]:
        return self.walker.request(step_id, forward, lateral, rotate, duration, stop)

    def set_external_force(self, link: str, force_world: np.ndarray | None,
                           point_local: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Apply ``force_world`` [N] (world frame) at ``point_local`` [m] (in the URDF link frame) of
        ``link`` at every physics step until cleared with None (test disturbances, benchmarks)."""
        if force_world is None:
            self._ext_forces.pop(link, None)
            return
        f = np.asarray(force_world, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            raise ValueError('force must be 3 finite numbers')
        self._ext_forces[link] = (self.link_index[link], f.tolist(), np.asarray(point_local, dtype=float))

    def _apply_external_forces(self) -> None:
        for li, f, pl in self._ext_forces.values():
            ls = pb.getLinkState(self.robot, li, computeForwardKinematics=True, physicsClientId=self.cid)
            p = np.array(ls[4]) + quaternion_to_matrix(*ls[5]) @ pl
            pb.applyExternalForce(self.robot, li, f, p.tolist(), pb.WORLD_FRAME, physicsClientId=self.cid)

    def set_valve_dynamics(self, friction: float, spring: float, damping: float) -> None:
        if self.valve is None:
            raise RuntimeError('no valve in the world')
        for v in (friction, spring, damping):
            if not math.isfinite(v):
                raise ValueError('valve dynamics must be finite')
        self.valve.set_dynamics(friction, spring, damping)

    # ------------------------------------------------------------------------------------- step
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps: impedance torques, valve dynamics, hands, walker, physics."""
        cid, r = self.cid, self.robot
        rev_ids, zeros, nj = self.rev_ids, self._zeros, len(self.rev_ids)
        ctrl = self.controller
        for _ in range(n):
            blend = ctrl.resume_step()
            if blend is not None:   # after a watchdog hold: the set-point ramps from the held pose
                ts = self.tq_sel
                self._qref_all[ts], self._qdref_all[ts], self._ff_all[ts] = blend
            # joint_state() read them after the last physics step (the sim node's every tick): no new read
            read = self._states_read
            if read is not None and read[0] == self.steps:
                q, q_arr, qd = read[1:]
            else:
                st = pb.getJointStates(r, rev_ids, physicsClientId=cid)
                q = [s[0] for s in st]
                q_arr, qd = np.array(q), np.fromiter((s[1] for s in st), float, nj)
            g = pb.calculateInverseDynamics(r, q, zeros, zeros, physicsClientId=cid)
            # One fused law for all 39 joints (impedance joints, leg PD, finger elastic coupling):
            # tau = K (q_ref - q) + D (qd_ref - qd) + tau_ff + g(q), saturated.
            tau = (self._k_all * (self._qref_all - q_arr) + self._d_all * (self._qdref_all - qd)
                   + self._ff_all + np.asarray(g))
            np.minimum(tau, self._lim_all, out=tau)
            np.maximum(tau, -self._lim_all, out=tau)
            # Motor speed limit (URDF velocity): beyond it no torque that would accelerate further.
            tau[(np.abs(qd) > self._vel_all) & (tau * qd > 0.0)] = 0.0
            self._tau_all = tau
            pb.setJointMotorControlArray(r, rev_ids, pb.TORQUE_CONTROL, forces=tau.tolist(), physicsClientId=cid)
            if self.valve is not None:
                self.valve.apply()
            for side, h in self.hands.items():
                s0 = h.sigma
                h.update(self.dt)
                if h.sigma != s0:
                    self._qref_all[self.finger_sel[side]] = h.finger_targets()
            if self.steps % 10 == 0:
                for h in self.hands.values():
                    msg = h.check_grasp(self.valve)
                    if msg:
                        self.events.append(msg)
            if self.walker.busy:
                self.step_events.extend(self.walker.update(self.dt))
                self._move_base()
            if self._ext_forces:
                self._apply_external_forces()
            pb.stepSimulation(physicsClientId=cid)
            self.time += self.dt
            self.steps += 1

    def _link_name(self, index: int) -> str:
        if index < 0:
            return names.FRAME_BASE
        return next((n for n, i in self.link_index.items() if i == index), str(index))

    def _move_base(self) -> None:
        x, y, yaw = self.walker.pose
        pb.resetBasePositionAndOrientation(self.robot, [x, y, STAND_BASE_HEIGHT], yaw_quat(yaw),
                                           physicsClientId=self.cid)
        offs = self.walker.leg_offsets()
        self._qref_all[self.leg_sel] = [offs.get(n, 0.0) for n in LEG_JOINTS]
        self._apply_frame_inertia()

    def _apply_frame_inertia(self) -> None:
        """The base is moved kinematically (PyBullet sees it at rest), so the upper body would not feel the
        base's acceleration: apply the fictitious forces -m (a + alpha x r + omega x (omega x r)) at every
        upper-body link COM (r from the base origin; Coriolis neglected)."""
        ax, ay, alpha = self.walker.acceleration
        omega = self.walker.velocity[2]
        if ax == 0.0 and ay == 0.0 and alpha == 0.0 and omega == 0.0:
            return
        states = pb.getLinkStates(self.robot, self._upper_links, computeForwardKinematics=1,
                                  physicsClientId=self.cid)
        com = np.array([ls[0] for ls in states])
        rx, ry = com[:, 0] - self.walker.pose[0], com[:, 1] - self.walker.pose[1]
        # a + alpha z x r + omega z x (omega z x r), all planar (closed form: np.cross is slow).
        acc_x = ax - alpha * ry - omega * omega * rx
        acc_y = ay + alpha * rx - omega * omega * ry
        fx, fy = -self._upper_masses * acc_x, -self._upper_masses * acc_y
        for li, p, f_x, f_y in zip(self._upper_links, com.tolist(), fx.tolist(), fy.tolist()):
            pb.applyExternalForce(self.robot, li, [f_x, f_y, 0.0], p, pb.WORLD_FRAME, physicsClientId=self.cid)

    # ---------------------------------------------------------------------------------- outputs
    def joint_state(self) -> JointStateSample:
        """31 robot joints (names.ROBOT_JOINTS order) + the two synergies."""
        st = pb.getJointStates(self.robot, self._state_ids, physicsClientId=self.cid)
        self._ft_read = (self.steps, {'left': st[-2][2], 'right': st[-1][2]})
        st = st[:-2]
        q = [s[0] for s in st]
        q_arr, qd = np.array(q), np.fromiter((s[1] for s in st), float, len(st))
        self._states_read = (self.steps, q, q_arr, qd)   # step() starts from these while no physics step ran since
        eff = self._tau_all
        self.controller.tau = eff[self.tq_sel]
        n = len(self.robot_sel)
        sel = self.robot_sel
        position, velocity, effort = np.empty(n + 2), np.empty(n + 2), np.empty(n + 2)
        position[:n], velocity[:n], effort[:n] = q_arr[sel], qd[sel], eff[sel]
        hl, hr = self.hands['left'], self.hands['right']
        position[n:] = hl.sigma, hr.sigma
        velocity[n:] = hl.sigma_rate, hr.sigma_rate
        effort[n:] = (hl.grip_force if hl.grasped else 0.0), (hr.grip_force if hr.grasped else 0.0)
        return JointStateSample(names=self._js_names, position=position, velocity=velocity, effort=effort)

    def wrench(self, side: str) -> np.ndarray:
        """[Fx Fy Fz Mx My Mz] ([N], [Nm]) the hand + environment exert on the ``side`` F/T sensor,
        in the sensor frame, moments about the sensor origin."""
        read = self._ft_read
        if read is not None and read[0] == self.steps:
            fx, fy, fz, mx, my, mz = read[1][side]
        else:
            fx, fy, fz, mx, my, mz = pb.getJointState(self.robot, self.ft_ids[side], physicsClientId=self.cid)[2]
        fx, fy, fz, mx, my, mz = -fx, -fy, -fz, -mx, -my, -mz
        cx, cy, cz = self.ft_com[side]
        # PyBullet reports moments about the child COM (URDF: at the origin): m += c x f (written out: np.cross
        # costs ~20x more on 3-vectors)
        return np.array((fx, fy, fz, mx + cy * fz - cz * fy, my + cz * fx - cx * fz, mz + cx * fy - cy * fx))

    def imu(self) -> ImuSample:
        x, y, yaw = self.walker.pose
        rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        a = np.array([self.walker.acceleration[0], self.walker.acceleration[1], GRAVITY])
        return ImuSample(np.array(yaw_quat(yaw)), np.array([0.0, 0.0, self.walker.velocity[2]]), rz.T @ a)

    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth base (waist) position [m] and quaternion (x, y, z, w) in world."""
        pos, quat = pb.getBasePositionAndOrientation(self.robot, physicsClientId=self.cid)
        return np.array(pos), np.array(quat)

    def link_pose(self, link: str) -> tuple[np.ndarray, np.ndarray]:
        """World position [m] and rotation matrix of a URDF link frame."""
        if link == names.FRAME_BASE:
            p, q = self.base_pose()
            return p, quaternion_to_matrix(*q)
        ls = pb.getLinkState(self.robot, self.link_index[link], computeForwardKinematics=True,
                             physicsClientId=self.cid)
        return np.array(ls[4]), quaternion_to_matrix(*ls[5])

    def set_ground_visible(self, visible: bool) -> None:
        """Show or hide the floor from the camera (alpha 0 is skipped by TinyRenderer)."""
        self.config.camera.render_ground = bool(visible)
        rgba = [*GROUND_RGBA[:3], 1.0 if visible else 0.0]
        pb.changeVisualShape(self.ground, -1, rgbaColor=rgba, physicsClientId=self.cid)

    def camera_intrinsics(self) -> Intrinsics:
        return intrinsics(self.config.camera)

    def render_camera(self) -> CameraFrame:
        """Render RGB + registered depth from the torso camera (TinyRenderer, no shadows)."""
        cp = self.config.camera
        pos, rot = self.link_pose(names.FRAME_CAMERA)
        light = {} if self.light is None else {
            'lightDirection': list(self.light.direction), 'lightAmbientCoeff': self.light.ambient,
            'lightDiffuseCoeff': self.light.diffuse, 'lightSpecularCoeff': self.light.specular}
        _, _, rgba, zbuf, _ = pb.getCameraImage(
            cp.width, cp.height, view_matrix(pos, rot), projection_matrix(cp), shadow=0,
            renderer=pb.ER_TINY_RENDERER, flags=pb.ER_NO_SEGMENTATION_MASK, physicsClientId=self.cid, **light)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(cp.height, cp.width, 4)[:, :, :3].copy()
        depth = depth_from_zbuffer(np.asarray(zbuf).reshape(cp.height, cp.width), cp)
        return CameraFrame(rgb, sensor_depth(depth, cp, self.rng, rgb), intrinsics(cp), pos, rot)

    def grasped(self, side: str) -> bool:
        return self.hands[side].grasped

    def close(self) -> None:
        try:
            pb.disconnect(physicsClientId=self.cid)
        except Exception:  # noqa: BLE001 - already disconnected
            pass
        self._tmp.cleanup()


def valve_from_request(position: np.ndarray | None, quat_xyzw: np.ndarray | None, stand_height: float,
                       robot_start: tuple[float, float, float], base: ValveParams) -> ValveParams:
    """Valve params from a ResetWorld-like request (see sim/README.md for the rules).

    * position all zero and identity orientation -> ``base`` (the configured default) pose;
    * ``stand_height`` > 0 overrides the hub height;
    * identity orientation -> the valve faces the robot start (z horizontal, toward the robot);
      otherwise the quaternion (normalised) is the hub orientation.
    """
    v = copy.deepcopy(base)
    pos = np.zeros(3) if position is None else np.asarray(position, dtype=float)
    q = np.array([0.0, 0.0, 0.0, 1.0]) if quat_xyzw is None else np.asarray(quat_xyzw, dtype=float)
    identity = np.allclose(q, [0, 0, 0, 1]) or np.allclose(q, [0, 0, 0, 0])
    if np.allclose(pos, 0.0) and identity:
        pos = np.asarray(base.position, dtype=float).copy()
        if not np.allclose(robot_start, (0.0, 0.0, 0.0)):
            # keep the default placement relative to the robot
            x, y, yaw = robot_start
            c, s = math.cos(yaw), math.sin(yaw)
            pos = np.array([x + c * pos[0] - s * pos[1], y + s * pos[0] + c * pos[1], pos[2]])
    if stand_height > 0.0:
        pos[2] = stand_height
    v.position = tuple(float(x) for x in pos)
    if identity:
        rot = facing_rotation(pos, np.array(robot_start[:2]))
    else:
        n = np.linalg.norm(q)
        if not np.isfinite(n) or n < 1e-9:
            raise ValueError('valve orientation quaternion is not finite / zero')
        rot = quaternion_to_matrix(*q / n)
    v.rotation = tuple(tuple(float(x) for x in row) for row in rot)
    return v



@dataclass
class ResetRequest:
    """A ResetWorld request as plain numbers, defaults as in the message (sim_node decodes the service request
    into it; ResetWorld.srv documents the fields): 0 = the default for ``valve_radius`` and ``stand_height``, a
    negative dynamics field keeps the default one; an all-zero position with identity orientation = the default
    valve pose."""

    robot_start: tuple[float, float, float] = (0.0, 0.0, 0.0)    # x, y [m], yaw [rad]
    remove_valve: bool = False
    valve_position: tuple[float, float, float] = (0.0, 0.0, 0.0)             # [m] world
    valve_orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)   # x, y, z, w
    valve_radius: float = 0.0            # [m]
    stand_height: float = 0.0            # [m]
    friction_torque: float = 0.0         # [Nm]
    spring_stiffness: float = 0.0        # [Nm/rad]
    viscous_damping: float = 0.0         # [Nm s/rad]
    seed: int = 0
    valve_material: str = ''             # '' = red (simulation/scene.py MATERIALS)
    scene: str = ''                      # '' = open (simulation/scene.py SCENES)
    clutter_seed: int = 0

    @classmethod
    def of(cls, req: Any) -> ResetRequest:
        """The fields of a ``coman_valve_msgs/ResetWorld`` request (read by name: no message import here)."""
        p, o, s = req.valve_pose.position, req.valve_pose.orientation, req.robot_start
        return cls(robot_start=(s.x, s.y, s.theta), remove_valve=bool(req.remove_valve),
                   valve_position=(p.x, p.y, p.z), valve_orientation=(o.x, o.y, o.z, o.w),
                   valve_radius=req.valve_radius, stand_height=req.stand_height, friction_torque=req.friction_torque,
                   spring_stiffness=req.spring_stiffness, viscous_damping=req.viscous_damping, seed=int(req.seed),
                   valve_material=str(req.valve_material), scene=str(req.scene), clutter_seed=int(req.clutter_seed))


def reset_options(req: ResetRequest, default_valve: ValveParams, default_position: tuple[float, float, float],
                  dt: float) -> ResetOptions:
    """The world a ResetWorld asks for, from the configured ``default_valve`` at ``default_position`` [m]
    (physics step ``dt`` [s]). Raises ValueError (not finite, outside the world, negative radius or height) or
    ValveConfigError (a valve that cannot be simulated) naming the fields; nothing is changed then."""
    start = tuple(float(v) for v in req.robot_start)
    if not all(math.isfinite(v) for v in start):
        raise ValueError('robot_start is not finite')
    px, py, pz = (float(v) for v in req.valve_position)
    far = [f'{k} {v:g} m' for k, v in (('robot_start.x', start[0]), ('robot_start.y', start[1]),
                                        ('valve_pose.position.x', px), ('valve_pose.position.y', py))
           if math.isfinite(v) and abs(v) > WORLD_HALF_SIZE]
    if far:
        raise ValueError(f'outside the +-{WORLD_HALF_SIZE:g} m world: {", ".join(far)}')
    spec = SceneSpec(req.scene or 'open', req.valve_material or 'red', int(req.clutter_seed))
    spec.validate()
    if req.remove_valve:
        return ResetOptions(robot_start=start, valve=None, seed=int(req.seed), scene=spec)
    # A NaN would fail the "given?" tests below and silently become the default: refuse it instead.
    fields = {'valve_radius': (req.valve_radius,), 'friction_torque': (req.friction_torque,),
              'spring_stiffness': (req.spring_stiffness,), 'viscous_damping': (req.viscous_damping,),
              'stand_height': (req.stand_height,), 'valve_pose.position.x': (px,), 'valve_pose.position.y': (py,),
              'valve_pose.position.z': (pz,), 'valve_pose.orientation': req.valve_orientation}
    bad = [k for k, vs in fields.items() if not all(math.isfinite(float(v)) for v in vs)]
    if bad:
        raise ValueError(f'not finite: {", ".join(bad)}')
    # 0 means "the default" (ResetWorld.srv); a negative value is no radius or height at all
    negative = [f'{k} {float(getattr(req, k)):g}' for k in ('valve_radius', 'stand_height')
                if float(getattr(req, k)) < 0.0]
    if negative:
        raise ValueError(f'negative: {", ".join(negative)} m (0 = the default)')
    base = ValveParams(**{**default_valve.__dict__})
    base.position = default_position
    base.material, base.mount = spec.material, 'wall' if spec.on_wall else 'post'
    if req.valve_radius > 0.0:
        base.radius = float(req.valve_radius)
    for field_name in ('friction_torque', 'spring_stiffness', 'viscous_damping'):
        v = float(getattr(req, field_name))
        if v >= 0.0:
            setattr(base, field_name, v)
    valve = valve_from_request(np.array([px, py, pz]), np.array(req.valve_orientation, dtype=float),
                               float(req.stand_height), start, base)
    valve.validate()
    valve.check_stable(dt)
    if spec.on_wall:
        wall_frame(np.asarray(valve.position), np.asarray(valve.rotation))     # refuses a vertical valve axis
    return ResetOptions(robot_start=start, valve=valve, seed=int(req.seed), scene=spec)

TORSO_X_IN_BASE = 0.0203    # [m] torso origin ahead of the base (waist) origin at zero waist angles


def valve_position_ahead_of_torso(robot_start: tuple[float, float, float], distance: float, height: float,
                                  lateral: float = 0.0) -> np.ndarray:
    """World hub position [m] ``distance`` ahead of (and ``lateral`` left of) the torso origin of a robot
    standing at ``robot_start`` (x, y [m], yaw [rad]), at ``height`` above ground. With identity
    orientation in ResetWorld the valve then faces the robot. Reach: grasping needs distance <~ 0.43 m."""
    x, y, yaw = robot_start
    fwd = TORSO_X_IN_BASE + distance
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([x + c * fwd - s * lateral, y + s * fwd + c * lateral, height])
