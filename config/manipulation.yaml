# manipulation_node defaults (coman_valve_ros/manipulation/parameters.py specifies them, the motion ones from
# MotionConfig; test/test_foundation_parameters.py checks they agree). Paper: Ajoudani et al., Sec. III-A.
# Run: manipulation_node --ros-args --params-file config/manipulation.yaml
manipulation_node:
  ros__parameters:
    use_sim_time: true
    control_rate: 200.0                 # ArmTargets streaming rate [Hz] (sim time)
    default_rotate_angle: 1.5707963267948966 # Rotate angle when the command gives 0 [rad]
    max_rotate_angle: 3.141592653589793 # bound on |angle| of one Rotate [rad]
    reach_speed: 0.12                   # mean Cartesian hand speed of Reach/Disengage quintics [m/s]
    reach_min_duration: 1.5             # shortest Reach/Disengage [s]
    pregrasp_offset: 0.08               # pre-grasp distance of the hands from the rim along the approach [m]
    approach_duration: 1.5              # Grasp: approach from pre-grasp to grasp pose [s]
    close_duration: 1.0                 # Grasp: SoftHand closing ramp [s]
    grasp_settle: 0.5                   # Grasp: wait after closing before grasped [s]
    grasp_closure: 1.0                  # SoftHand synergy set-point when grasping [0..1]
    grip_force: 0.0                     # SoftHand grip force bound [N]; <= 0 = simulator default
    rotate_speed: 0.5                   # mean valve angular speed of Rotate [rad/s]
    rotate_settle: 2.0                  # Rotate: hold at the arc end before rotated (Eq. (6) keeps adapting) [s]
    open_duration: 0.8                  # Release: SoftHand opening ramp [s]
    release_settle: 0.3                 # Release: wait after opening [s]
    disengage_retreat: 0.12             # Disengage: retreat from the rim along -approach [m]
    clik_gain: 20.0                     # CLIK task-error gain [1/s]
    arc_centering: 0.5                  # grasp points moved back by this fraction of the planned rotation (0.5 = arc centred on 3/9 o'clock, 0 = start there) [-]
    adapt_grasp_to_height: true         # grasp valves above/below the torso height lower/higher on the rim, hands turned about the rim tangent (core.grasp_planner.height_grasp_variant, what walking_node plans stances for); false = always 9/3 o'clock
    approach_closure: 0.15              # SoftHand pre-shape during Reach and the Grasp approach [0..1]
    reach_standoff: 0.08                # Reach passes this far behind the pre-grasp pose first [m]
    grasp_squeeze: -0.008               # approach end beyond the rim centre line along hand z [m] (< 0: stop short, the closing fingers pull the hand on)
    grasp_pitch: 0.17                   # hand tilt about its y axis at the grasp (+left/-right) to centre the wrist pitch range on the Rotate arc [rad]
    null_gain: 0.5                      # CLIK Chan & Dubey joint-limit gradient gain [rad^2/s]
    posture_gain: 1.0                   # Rotate: null-space pull towards the best-realizing arm posture [1/s]; 0 = off
    posture_stiffness: [1000.0, 100.0, 100.0, 50.0, 50.0, 50.0]
      # hand-frame stiffness diagonal the Rotate posture is chosen for [N/m x3, Nm/rad x3]
    approach_contact_force: 6.0         # Grasp approach: a wrist force change along hand y/z above this = blocked (e.g. a finger on a spoke): re-grasp further along the rim [N]
    regrasp_shift: 0.2617993877991494   # how far along the rim a re-grasp moves the grasp points [rad]
    max_regrasps: 2                     # re-grasps before Grasp gives up [-]
    spoke_clearance: 0.4363323129985824 # grasp points keep this angle from every spoke felt so far (spoke memory, advanced by the measured turn) [rad]
    max_grasp_shift: 0.6108652381980153 # largest shift of the grasp points along the rim from the nominal (arc_centering) plan to avoid spokes [rad]
    max_valve_radius: 0.3               # valve data with a larger radius is rejected [m]
    grasp_min_grip_force: 1.0           # Grasp ends only when both SoftHands report at least this grip (synergy joint effort, 0 when closed on air) [N]; otherwise re-grasp further along the rim; 0 = no check
