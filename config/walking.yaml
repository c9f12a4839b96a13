# walking_node parameters (defaults; descriptions, units and ranges are declared in coman_valve_ros/walking/parameters.py).
# Step limits are COMAN scale; the simulator lengthens steps to its own velocity/acceleration limits.
walking_node:
  ros__parameters:
    use_sim_time: true
    step.max_forward: 0.08                  # largest |forward| of one step [m]
    step.max_lateral: 0.05                  # largest |lateral| of one step [m]
    step.max_rotate: 0.2                    # largest |rotate| of one step [rad]
    step.max_forward_velocity: 0.1          # mean forward speed over a step [m/s]
    step.max_lateral_velocity: 0.0625       # mean lateral speed over a step [m/s]
    step.max_yaw_rate: 0.25                 # mean yaw rate over a step [rad/s]
    step.min_duration: 0.8                  # shortest step [s]
    goal.position_tolerance: 0.004          # walk goal reached when the odometry is this close [m]
    goal.heading_tolerance: 0.005           # walk goal heading tolerance [rad]
    goal.replan_position: 0.005             # executed-step deviation that triggers a re-plan [m]
    goal.replan_heading: 0.005              # executed-step heading deviation that triggers a re-plan [rad]
    max_distance: 5.0                       # walk commands farther than this are rejected [m]
    max_rotation: 6.283185307179586             # walk commands turning more than this are rejected [rad]
    status_timeout: 2.0                     # stop when the base stays silent this long (+3 step durations) [s]
    control_rate: 20.0                      # tick rate: timeouts, approach, odometry [Hz] (sim time)
    approach.position_tolerance: 0.01       # approach succeeds within this valve position error [m]
    approach.heading_tolerance: 0.02        # approach heading tolerance [rad]
    approach.observe_timeout: 6.0           # wait for a fresh confirmed ValveData at most [s]
    approach.settle_time: 0.5               # estimates must be captured this long after the walk stopped [s]
    approach.max_leg_distance: 0.6          # walk at most this far between observations [m]
    approach.replan_distance: 0.6           # re-plan the stance once when closer than this [m]
    approach.default_rotation: 1.5707963267948966  # rotation the stance must allow when the goal gives 0 [rad]
    approach.default_timeout: 240.0         # approach timeout when the goal gives 0 [s] (sim time)
    approach.blind_distance: 0.6            # no fresh estimate: walk at most this far on odometry (once) [m]
    dead_reckoning.rate: 2.0                # after an approach finished on odometry: rate of the dead-reckoned ValveData [Hz]
    dead_reckoning.confidence_factor: 0.8   # confidence of a dead-reckoned ValveData relative to its source [-]
    placement.distance_min: 0.15            # stance search: nearest base-to-valve distance [m]
    placement.distance_max: 0.6             # stance search: farthest base-to-valve distance [m]
    placement.distance_step: 0.025          # stance search: distance grid step [m]
    placement.lateral_max: 0.06             # stance search: largest lateral offset [m]
    placement.lateral_step: 0.02            # stance search: lateral grid step [m]
    placement.heading_max: 0.2              # stance search: largest heading offset [rad]
    placement.heading_step: 0.05            # stance search: heading grid step [rad]
    placement.nominal_distance: 0.32        # stance search: where the coordinate search starts [m] (valve 0.30 m ahead of the torso)
    goal.max_corrections: 3                 # correction re-plans after the plan ran out [-]
    approach.max_iterations: 10             # valve observations used at most per approach [-]
    ik.arc_samples: 9                       # arc poses checked by IK per candidate stance [-]
    step.strategy: 'auto'                   # step planner strategy
    placement.search: 'coordinate'          # stance search: coordinate | grid
    ik.grasp_model: 'manipulation'          # whose hand poses the IK check uses: manipulation | core
    odom_frame: 'odom'                      # frame_id of the odometry
    urdf_path: ''                           # robot URDF; empty = the simulation package model
