"""Pure parts of perception_node: frame pairing by stamp, the why-no-valve report, the parameter composition."""
from __future__ import annotations

from dataclasses import fields

import pytest

from coman_valve_ros.perception import DetectorParams
from coman_valve_ros.perception.diagnostics import RejectionReport
from coman_valve_ros.perception.pairing import KEEP, TIME_BACK_NS, FramePairer
from coman_valve_ros.perception.rim_fit import RimFitParams, RimModelParams
from coman_valve_ros.perception.segmentation import SegmentationParams

MS = 1_000_000
TOL = 1 * MS


def test_frames_pair_by_stamp_in_either_order():
    pairer = FramePairer()
    assert pairer.offer('d1', 100 * MS, False, TOL).pair is None
    assert pairer.offer('c1', 100 * MS, True, TOL).pair == ('c1', 'd1')       # (colour, depth) whatever came first
    assert pairer.offer('c2', 200 * MS, True, TOL).pair is None
    assert pairer.offer('d2', 200 * MS + TOL, False, TOL).pair == ('c2', 'd2')   # within the tolerance
    assert pairer.last_pair_ns == 200 * MS                                      # the colour stamp
    assert pairer.offer('c3', 300 * MS, True, TOL).pair is None
    assert pairer.offer('d3', 300 * MS + TOL + 1, False, TOL).pair is None      # just beyond it


def test_frames_older_than_a_pair_are_dropped_and_few_are_kept():
    pairer = FramePairer()
    for k in range(KEEP + 2):
        pairer.offer(f'c{k}', k * 100 * MS, True, TOL)
    assert pairer.offer('d0', 0, False, TOL).pair is None          # its colour frame was evicted (oldest first)
    assert pairer.offer('d2', 200 * MS, False, TOL).pair == ('c2', 'd2')
    assert pairer.offer('d1', 100 * MS, False, TOL).pair is None   # c1 was older than the pair: dropped


def test_a_late_pair_is_not_handed_out():
    pairer = FramePairer()
    pairer.offer('c', 500 * MS, True, TOL)
    assert pairer.offer('d', 500 * MS, False, TOL).pair is not None
    pairer.offer('c_old', 400 * MS, True, TOL)
    late = pairer.offer('d_old', 400 * MS, False, TOL)
    assert late.pair is None and late.out_of_order.startswith('pair stamped 0.100 s before')
    assert pairer.last_pair_ns == 500 * MS


def test_time_going_back_restarts_pairing():
    pairer = FramePairer()
    pairer.offer('c', 30_000 * MS, True, TOL)
    pairer.offer('d', 30_000 * MS, False, TOL)
    for k in range(KEEP):           # old-timeline leftovers that never find a partner
        pairer.offer(f'c{k}', (31_000 + k) * MS, True, TOL)
    small_step = pairer.offer('c_ok', 30_000 * MS - TIME_BACK_NS + MS, True, TOL)
    assert small_step.time_went_back == ''                   # a late frame, not another timeline
    restarted = pairer.offer('c_new', 3_000 * MS, True, TOL)
    assert restarted.time_went_back.startswith('frame stamped 27.000 s before the last pair')
    assert pairer.last_pair_ns is None
    assert pairer.offer('d_new', 3_000 * MS, False, TOL).pair == ('c_new', 'd_new')


def test_rejection_report_is_throttled_and_counts_since_the_last_one():
    report = RejectionReport(now=0.0)
    report.frames += 3
    report.note('no_red_pixels', 'none')
    report.note('stale_frame', 'old')
    report.note('no_red_pixels', 'still none')
    assert report.due(1.0, 2.0) is None                      # the period has not passed
    text = report.due(2.0, 2.0)
    assert text == ('3 frames, 0 confirmed valve estimates; not confirmed because: no_red_pixels x2, '
                    'stale_frame x1; last: no_red_pixels: still none')
    assert report.frames == 0 and not report.reasons
    report.confirmed += 1
    assert report.due(5.0, 2.0) is None                       # nothing noted: nothing to say
    assert report.confirmed == 0


def test_detector_params_compose_the_segmentation_and_rim_model_fields():
    """Each shared field is declared once (SegmentationParams, RimModelParams); DetectorParams takes them flat."""
    names = [f.name for f in fields(DetectorParams)]
    assert len(names) == len(set(names)) == 38
    p = DetectorParams(sat_min=100, tube_radius=0.02, refine_iterations=7, min_angular_coverage=0.6)
    assert p.segmentation() == SegmentationParams(sat_min=100)
    rim = p.rim_fit(1.0, 500.0)
    band = p.band_noise_factor * p.depth_sigma(1.0) + p.band_floor
    assert isinstance(rim, RimFitParams)
    assert rim == RimFitParams(tube_radius=0.02, refine_iterations=7, plane_threshold=band, circle_threshold=band,
                               inlier_threshold=band, lateral_tolerance=p.depth_sigma(1.0) + 2.0 / 500.0,
                               min_arc_coverage=0.6)
    for part in (SegmentationParams, RimModelParams):
        for f in fields(part):
            assert getattr(DetectorParams(), f.name) == f.default, f.name


@pytest.mark.parametrize('kwargs, problem', [
    ({'radius_min': 0.3}, 'radius_min 0.3 must be < radius_max 0.3'),
    ({'min_range': 5.0}, 'min_range 5.0 must be < max_range 4.0'),
    ({'hue_low_max': 170}, 'hue_low_max must be < hue_high_min'),
    ({'mask_source': 'sonar'}, "mask_source 'sonar' is not one of colour, depth, both"),
    ({}, ''),
])
def test_detector_params_inconsistency(kwargs, problem):
    assert DetectorParams(**kwargs).inconsistency() == problem
