# The mission profile: per-node parameters the mission runner (coman-valve scenario / demo / montecarlo) applies on
# top of each node's own config/<node>.yaml (the launcher passes this file after it). Only what a mission needs
# differently from a node started by hand is here; the per-run values (seed, clock mode, bag folder, ...) come
# from the runner's options.
# By hand, the same profile: walking_node --ros-args --params-file config/walking.yaml --params-file config/mission.yaml
walking_node:
  ros__parameters:
    # Stand where manipulation_node's grasp and arcs are validated (the demo stands 0.275 m from the valve);
    # farther stances are IK-feasible but the hands' approach meets the spokes, and a grasp far out stretches an
    # elbow: a stretched arm is stiff along itself whatever its joints (issue 20: at 0.33 the right hand's z
    # realized 40-180 x the planned 100 N/m at the start of a Rotate, and 30 N faults followed).
    placement.distance_max: 0.28            # stance search: farthest base-to-valve distance [m]
sim_node:
  ros__parameters:
    # Lockstep missions: /clock with every tick, so each node's clock (and what it stamps: states, hand
    # commands) follows the tick the sim is at. By hand the sim thins /clock to 50 Hz (config/sim.yaml).
    clock_rate: 0.0                         # [Hz sim] /clock rate; 0 = with every joint_states tick
