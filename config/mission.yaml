# The mission profile: per-node parameters the mission runner (coman-valve scenario / demo / montecarlo) applies on
# top of each node's own config/<node>.yaml (the launcher passes this file after it). Only what a mission needs
# differently from a node started by hand is here; the per-run values (seed, clock mode, bag folder, ...) come
# from the runner's options.
# By hand, the same profile: walking_node --ros-args --params-file config/walking.yaml --params-file config/mission.yaml
walking_node:
  ros__parameters:
    # Stand where manipulation_node's grasp and arcs are validated (valve about 0.30 m ahead of the torso);
    # farther stances are IK-feasible but the hands' approach meets the spokes.
    placement.distance_max: 0.33            # stance search: farthest base-to-valve distance [m]
sim_node:
  ros__parameters:
    # Lockstep missions: /clock with every tick, so each node's clock (and what it stamps: states, hand
    # commands) follows the tick the sim is at. By hand the sim thins /clock to 50 Hz (config/sim.yaml).
    clock_rate: 0.0                         # [Hz sim] /clock rate; 0 = with every joint_states tick
