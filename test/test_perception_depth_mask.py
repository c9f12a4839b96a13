"""The depth mask (mask_source 'depth'): thin structures in front of their surroundings, whatever their paint.
Synthetic depth first (a thin bar kept, a wide box face and scattered holes not), then simulator frames of the
cluttered wall: a grey and a yellow wheel found within millimetres, a wall whose wheel was removed gives nothing,
and the colour mode still says it sees no red."""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from coman_valve_ros.perception import DetectorParams, PinholeCamera, ValveDetector
from coman_valve_ros.perception.camera_pose import CameraPoseSource
from coman_valve_ros.perception.segmentation import SegmentationParams, thin_near_mask
from coman_valve_ros.simulation.camera import CameraParams
from coman_valve_ros.simulation.scene import SceneSpec
from coman_valve_ros.simulation.valve import ValveParams
from coman_valve_ros.simulation.world import ComanWorld, ResetOptions, WorldConfig

FACING = ((0.0, 0.0, -1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0))        # hub z toward the robot at the origin


def test_thin_structures_are_kept_wide_faces_and_holes_are_not() -> None:
    z = np.full((240, 320), 1.5, np.float32)                  # a wall
    z[100:106, 40:280] = 1.35                                 # a bar 6 px high, 15 cm in front: thin
    z[150:230, 200:300] = 1.3                                 # a box face 100 x 80 px: wide
    rng = np.random.default_rng(0)
    z[rng.random(z.shape) < 0.05] = np.nan                    # 5 % dropout everywhere
    mask = thin_near_mask(z, 290.0, SegmentationParams(mask_source='depth')) > 0
    assert mask[100:106, 60:260].mean() > 0.95
    assert mask[160:220, 215:285].mean() < 0.02                # the box face's inside
    assert mask[10:90, 30:290].mean() < 0.01                  # the wall, holes and all


@pytest.fixture(scope='module')
def world():
    w = ComanWorld(WorldConfig(camera=CameraParams(width=320, height=240)))
    yield w
    w.close()


def _frame(world: ComanWorld, paint: str, remove_wheel: bool = False):
    valve = ValveParams(position=(1.2, 0.1, 0.8), rotation=FACING, radius=0.15, material=paint, mount='wall')
    world.reset(ResetOptions(valve=valve, seed=2, scene=SceneSpec('cluttered_wall', paint, 7)))
    if remove_wheel:
        pb.removeBody(world.valve.body, physicsClientId=world.cid)
    return world.render_camera(), valve


def _detect(world: ComanWorld, frame, source: str):
    k = world.camera_intrinsics()
    cam = PinholeCamera.from_k(k.k, k.width, k.height)
    return ValveDetector(DetectorParams(mask_source=source)).detect(frame.rgb, frame.depth, cam,
                                                                      CameraPoseSource().pose())


@pytest.mark.parametrize('paint', ['grey', 'yellow'])
def test_a_wheel_of_any_paint_on_the_cluttered_wall(world, paint: str) -> None:
    frame, valve = _frame(world, paint)
    det = _detect(world, frame, 'depth')
    assert det.estimate is not None, (det.reason, det.detail)
    p_t, r_t = world.link_pose('torso')
    centre = r_t.T @ (np.asarray(valve.position) - p_t)
    axis = r_t.T @ np.asarray(valve.rotation)[:, 2]
    assert np.linalg.norm(det.estimate.center - centre) < 0.005
    assert abs(det.estimate.radius - valve.radius) < 0.003
    assert np.degrees(np.arccos(min(1.0, float(det.estimate.axis @ axis)))) < 2.0
    assert _detect(world, frame, 'colour').reason == 'no_red_pixels'       # the colour hint alone sees nothing


def test_a_wall_without_its_wheel_gives_nothing(world) -> None:
    frame, _ = _frame(world, 'grey', remove_wheel=True)
    det = _detect(world, frame, 'depth')
    assert det.estimate is None, det.detail
