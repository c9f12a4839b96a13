"""Valve perception (pure OpenCV + numpy, no rclpy): the rim's centre, axis and radius from RGB-D pixels.

- :mod:`.segmentation`: HSV red mask (both red hue ranges) and connected components.
- :mod:`.rim_fit`: robust 3D fit of the rim torus (RANSAC plane -> RANSAC circle -> IRLS least squares).
- :mod:`.detector`: one frame -> :class:`ValveEstimate` in ``torso`` or a rejection reason.
- :mod:`.tracker`: N consistent detections confirm a valve; smoothed estimate and confidence.
- :mod:`.overlay`: the fitted model drawn on the colour image.
- :mod:`.camera_pose`: the optical frame's pose in ``torso`` from the robot model.
- :mod:`.pairing`: colour/depth frames paired by stamp; :mod:`.ros_image`: sensor_msgs/Image <-> numpy;
  :mod:`.diagnostics`: why no valve is confirmed (throttled counts).

Synthetic RGB-D frames for tests are :mod:`coman_valve_ros.testing.synthetic`.
"""
from coman_valve_ros.perception.detector import REASONS, Detection, DetectorParams, ValveDetector, ValveEstimate
from coman_valve_ros.perception.geometry import PinholeCamera, valve_frame_rotation
from coman_valve_ros.perception.tracker import TrackerParams, TrackState, ValveTracker

__all__ = ['REASONS', 'Detection', 'DetectorParams', 'PinholeCamera', 'TrackState', 'TrackerParams',
           'ValveDetector', 'ValveEstimate', 'ValveTracker', 'valve_frame_rotation']
