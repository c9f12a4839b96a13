# markers_node defaults (coman_valve_ros/nodes/markers_node.py PARAMETERS; test/test_foundation_parameters.py
# checks they agree). Run: markers_node --ros-args --params-file config/markers.yaml
# In RViz: a MarkerArray display on /coman/markers (fixed frame torso, or world with the sim's /tf).
markers_node:
  ros__parameters:
    use_sim_time: true
    publish_rate: 10.0                  # [Hz sim] MarkerArray rate
    show_ground_truth: true             # draw the simulator's valve too (namespace ground_truth; sim only)
    valve_tube_radius: 0.012            # [m] rim tube radius of the drawn valve estimate
    stiffness_scale: 0.0005             # [m/(N/m)] ellipsoid diameter per unit of stiffness
    stiffness_max_diameter: 0.4         # [m] largest ellipsoid diameter drawn
    force_scale: 0.01                   # [m/N] wrench arrow length per newton
    force_max_length: 0.5               # [m] longest wrench arrow drawn
    hand_axis_length: 0.06              # [m] length of the hand target axes
    stale_after: 1.0                    # [s sim] a stream silent this long is no longer drawn
    valve_hold: 5.0                     # [s sim] the last confirmed valve estimate stays drawn this long
    tf_cache_time: 10.0                 # [s sim] history of /tf kept for look-ups
