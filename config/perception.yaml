# perception_node defaults (coman_valve_ros/nodes/perception_node.py PARAMETERS, from perception.detector.DetectorParams
# and perception.tracker.TrackerParams; test/test_foundation_parameters.py keeps them equal; the node adds
# descriptions and ranges; coman_valve_ros/perception/detector.py documents the pipeline).
# Run: perception_node --ros-args --params-file config/perception.yaml
perception_node:
  ros__parameters:
    use_sim_time: true
    # --- colour segmentation (OpenCV HSV: hue 0..179, sat/val 0..255); red wraps around hue 0 ---
    hue_low_max: 10               # red range 1: hue in [0, 10]
    hue_high_min: 170             # red range 2: hue in [170, 179]
    sat_min: 120                  # the valve is saturated red (~RGB 200,30,30 -> S ~217)
    val_min: 60                   # shaded rim pixels stay above this
    open_px: 3                    # [px] morphological opening of the mask (removes speckle)
    min_area_px: 120              # [px] smallest red component tried
    max_candidates: 3             # largest components tried per frame
    border_margin_px: 2           # [px] a component this close to the border is a partial view
    # --- candidate pixels: colour (red), depth (thin structures in front of their surroundings), or both ---
    mask_source: colour           # colour | depth | both
    thin_width: 0.05              # [m] widest structure taken as thin (rim tube, spoke), at thin_range
    thin_range: 0.5               # [m] the range the depth mask's square element is sized for
    thin_rise: 0.04               # [m] how far a thin structure stands in front of its surroundings
    thin_max_candidates: 8        # largest thin components tried per frame
    thin_max_residual: 0.008      # [m] RMS cap of a fit on thin structures (no colour check to back it)
    # --- valve model and sensor ---
    tube_radius: 0.012            # [m] rim tube radius of the valve model (sim: ValveParams.tube_radius)
    radius_min: 0.06              # [m] accepted rim radius range
    radius_max: 0.30
    min_range: 0.4                # [m] Xtion-like working range, for depth pixels and the valve centre
    max_range: 4.0
    depth_noise_a: 0.001          # [m]   expected depth noise sigma(z) = a + b z^2 (scales the bands)
    depth_noise_b: 0.0015         # [1/m]
    # --- fit ---
    max_points: 1500              # depth points fitted per candidate (random subsample)
    plane_iterations: 120         # RANSAC hypotheses
    circle_iterations: 120
    refine_iterations: 10         # Gauss-Newton iterations per robust pass (Huber, then Tukey)
    visible_residual: true        # residual along the ray to the visible tube surface (removes noise bias)
    band_noise_factor: 3.0        # RANSAC / inlier band = 3 sigma(z) + band_floor
    band_floor: 0.002             # [m]
    seed: 0                       # RANSAC seed: the same frame gives the same result
    # --- acceptance ---
    max_residual: 0.003           # [m] accepted RMS = max_residual + residual_noise_factor * sigma(z)
    residual_noise_factor: 1.5
    min_inliers: 120
    min_inlier_fraction: 0.5      # spokes are not rim inliers (~15-30 % of the red points)
    min_angular_coverage: 0.5     # share of 10-deg rim sectors with inliers, checked on the RANSAC arc
                                  # before the least squares too: shorter arcs (cut by the border, hidden
                                  # by the hands) are rejected; partial views get quality x coverage
    allow_partial_views: true     # fit rims cut by the image border (close range: the manipulation
                                  # stance); false = reject every rim touching the border
    min_rim_support: 0.7          # share of the fitted rim's centre line (in the image) on red pixels: the
                                  # colour check of the depth fit (rim parts without depth, e.g. < min_range)
    max_hole_occupancy: 0.5       # share of sectors just inside the rim with red points (spokes only)
    spoke_count: 3                # spokes whose directions go into ValveData.spoke_angles (0 = none)
    # --- temporal filter ---
    confirm_detections: 3         # consistent detections before "confirmed"
    position_tolerance: 0.03      # [m]   consistency gates
    axis_tolerance_deg: 8.0       # [deg]
    radius_tolerance: 0.015       # [m]
    filter_alpha: 0.5             # weight of a new detection in the smoothed estimate
    max_missed_frames: 3          # frames without a detection before the track is dropped
    # --- node ---
    sync_tolerance: 0.001         # [s] colour/depth stamps must agree this well
    max_frame_age: 0.5            # [s] on the node clock (sim time): older frames are dropped
    diagnostics_period: 2.0       # [s] wall time between why-no-valve reports
    publish_overlay: true
    publish_empty: true           # confidence-0 ValveData when there is no track
    camera_frame: camera          # expected frame_id of the images (optical frame)
    urdf_path: ''                 # '' = the simulation's sim/coman.urdf
