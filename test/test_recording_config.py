"""recorder_node's pure parts: its defaults, the topic selection, hidden topics, late publishers, message classes."""
from __future__ import annotations

import pytest

from coman_valve_ros import names
from coman_valve_ros.recording import RecorderOptions
from coman_valve_ros.recording.config import RecordingConfig, is_hidden, make_selection
from coman_valve_ros.recording.msgdefs import message_class
from coman_valve_ros.recording.qos import make_qos, unmatched_publishers
from coman_valve_ros.recording.topics import PatternError


def test_defaults_record_the_robot_and_the_clock_with_cameras_at_2_hz():
    config = RecordingConfig()
    topic_filter, limiter = make_selection(config.include, config.exclude, config.rate_limits)
    assert topic_filter.matches(names.JOINT_STATES) and topic_filter.matches(names.CLOCK)
    assert not topic_filter.matches('/rosout')
    assert limiter.interval_ns(names.CAMERA_COLOR) == int(0.95e9 / 2.0)
    assert limiter.interval_ns(names.PERCEPTION_OVERLAY) == int(0.95e9 / 2.0)
    assert limiter.interval_ns(names.JOINT_STATES) is None
    assert RecorderOptions().compression == 'zstd'


def test_selection_ignores_empty_entries_and_refuses_bad_patterns():
    topic_filter, _ = make_selection(['/coman/**', ''], ['', '/coman/camera/**'], [''])
    assert topic_filter.matches(names.JOINT_STATES) and not topic_filter.matches(names.CAMERA_COLOR)
    with pytest.raises(PatternError):
        make_selection(['coman/**'], [], [])
    with pytest.raises(PatternError):
        make_selection(['/coman/**'], [], ['/coman/**=fast'])


def test_hidden_topics():
    assert is_hidden('/coman/walking/approach/_action/feedback')
    assert not is_hidden(names.JOINT_STATES)


def test_late_publishers_that_a_recording_subscription_does_not_match():
    reliable, best_effort = make_qos(), make_qos(reliability='best_effort')
    latched = make_qos(durability='transient_local')
    assert unmatched_publishers('reliable', 'volatile', [reliable, best_effort]) == [best_effort]
    assert unmatched_publishers('best_effort', 'volatile', [reliable, best_effort]) == []
    assert unmatched_publishers('reliable', 'transient_local', [latched, reliable]) == [reliable]


def test_message_class():
    from sensor_msgs.msg import JointState

    assert message_class('sensor_msgs/msg/JointState') is JointState
    with pytest.raises(ValueError):
        message_class('sensor_msgs/JointState')
    with pytest.raises(ImportError):
        message_class('no_such_pkg/msg/Thing')
    with pytest.raises(AttributeError):
        message_class('sensor_msgs/msg/NoSuchMessage')
