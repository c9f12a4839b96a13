"""DualArmKinematics.sensor_loads: the model's weight below each F/T sensor equals what the simulated sensor reads
when the hand touches nothing (so the impedance loop's contact wrench is the contact alone)."""
from __future__ import annotations

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.core.kinematics import ARMS, DualArmKinematics
from coman_valve_ros.simulation.impedance import ImpedanceCommand
from coman_valve_ros.simulation.world import ComanWorld, ResetOptions, WorldConfig


def test_the_weight_below_the_sensors_is_what_the_simulated_sensors_read() -> None:
    world = ComanWorld(WorldConfig(valve=None))
    kin = DualArmKinematics.from_urdf()
    joints = [*names.ARM_JOINTS['left'], *names.ARM_JOINTS['right']]
    for q_d in (np.array([-0.4, 0.3, -0.2, -1.3, 0.5, 0.3, 0.4, -0.4, -0.3, 0.2, -1.3, -0.5, -0.3, -0.4]),
                np.array([0.2, 0.6, 0.5, -0.4, -1.0, -0.4, 0.7, -0.9, -0.1, -0.6, -2.0, 1.2, 0.5, -1.2])):
        world.reset(ResetOptions(valve=None))
        world.set_command(ImpedanceCommand(names=joints, position=q_d, velocity=np.zeros(14),
                                           stiffness=np.full(14, 100.0), damping=np.full(14, 3.0),
                                           effort=np.zeros(14)))
        world.step(3000)                                   # settled: no inertial load left
        js = world.joint_state()
        kin.update_positions(list(js.names), np.asarray(js.position))
        loads = kin.sensor_loads()
        for k, arm in enumerate(ARMS):
            p_s, R_s = kin.ft_sensor_pose(arm)
            m_sensor = loads[k, 3:] + np.cross(kin.hand_pose(arm)[0] - p_s, loads[k, :3])
            model = np.concatenate((R_s.T @ loads[k, :3], R_s.T @ m_sensor))
            assert np.linalg.norm(loads[k, :3]) > 8.5                      # about 0.9 kg below each sensor
            np.testing.assert_allclose(model, world.wrench(arm), atol=0.05)   # [N, Nm]
