# sim_node defaults (coman_valve_ros/nodes/sim_node.py declares the same values with descriptions
# and ranges; test/test_sim_config.py checks that they agree). Units: m, rad, s, N, Nm.
# Run: sim_node --ros-args --params-file config/sim.yaml
# Initial arm posture (initial_posture.*): arms down (ShSag 0), slightly out (ShLat +-0.15), elbows a little
# bent (Elbj -0.5): hands ~0.11 m ahead of the torso, 0.43 m above ground, clear of a valve the robot walks up
# to (the manipulation stance puts the valve ~0.30 m ahead of the torso), held by the default
# joint impedance (impedance.k_default.*, 150-200 Nm/rad on the arm) with gravity compensation.
sim_node:
  ros__parameters:
    clock_mode: 'paced'                     # 'paced' (real-time factor) or 'lockstep' (driven by the controller)
    real_time_factor: 1.0                   # paced mode: sim seconds per wall second; 0 = as fast as possible
    steps_per_tick: 5                       # lockstep: physics steps per control tick (5 at 1 kHz = 200 Hz)
    lockstep_timeout: 2.0                   # [s wall] lockstep: advance anyway if no command answers a tick
    lockstep_wait_for_controller: false     # lockstep: do not start before a command publisher and a joint_states subscriber are matched (reproducible starts in tests)
    physics_rate: 1000.0                    # [Hz] physics and joint impedance rate
    joint_states_rate: 500.0                # [Hz sim] paced mode: joint_states/wrench/clock rate (lockstep: per tick)
    clock_rate: 50.0                        # [Hz sim] /clock rate (node clocks in 20 ms steps); 0 = with every joint_states tick
    wrench_rate: 0.0                        # [Hz sim] wrist F/T wrench rate; 0 = with every joint_states tick
    imu_rate: 200.0                         # [Hz sim] IMU rate
    ground_truth_rate: 50.0                 # [Hz sim] ground-truth topics rate
    step_status_rate: 20.0                  # [Hz sim] BaseStepStatus EXECUTING rate while walking
    camera_enabled: true                    # render and publish the RGB-D camera
    camera_rate: 10.0                       # [Hz sim] camera rate
    camera_width: 320                       # [px] image width (640x480 renders ~4x slower, see sim/README.md)
    camera_height: 240                      # [px] image height
    camera_fov_vertical_deg: 45.0           # [deg] vertical field of view (Xtion-like 58x45 at 4:3)
    camera_render_ground: true              # draw the floor in the camera images (false: white, NaN depth; ~3.5x cheaper frames)
    depth_min_range: 0.4                    # [m] nearer depth -> NaN
    depth_max_range: 4.0                    # [m] farther depth -> NaN
    depth_noise_std_1m: 0.0015              # [m] depth noise std at 1 m (scales with z^2)
    depth_dropout: 0.01                     # probability that a valid depth pixel is NaN
    # structured light (Xtion-like; sim/README.md "Sensors")
    depth_baseline: 0.075                   # [m] projector to IR camera
    depth_ir_focal_px: 570.0                # [px] IR camera focal length at its native 640x480
    depth_disparity_step_px: 0.125          # [px] disparity resolution (1/8 px); 0 = not quantised
    depth_dark_luminance: 0.08              # rendered luminance below which the IR pattern is lost
    depth_dark_dropout: 0.8                 # probability that a dark pixel returns no depth
    depth_max_incidence_deg: 80.0           # [deg] surfaces seen more obliquely return no depth (90: no limit)
    depth_flying_pixel_jump: 0.03           # [m/m] depth edge: a neighbour this much farther, per metre of range
    depth_flying_pixel_rate: 0.5            # probability that an edge pixel returns a depth in between
    diagnostics_period: 1.0                 # [s wall] /diagnostics period (controller link statistics); 0 = off
    gui: false                              # PyBullet GUI instead of DIRECT
    seed: 0                                 # random seed (sensor noise) of the initial world; ResetWorld sets its own
    robot_start:
      x: 0.0                                # [m] initial base x in world
      y: 0.0                                # [m] initial base y in world
      yaw: 0.0                              # [rad] initial base yaw in world
    valve:
      present: true                         # initial world has a valve
      x: 1.0                                # [m] default valve hub x in world
      y: 0.0                                # [m] default valve hub y in world
      height: 0.85                          # [m] default valve centre height
      radius: 0.15                          # [m] default rim radius
      tube_radius: 0.012                    # [m] rim tube radius
      friction_torque: 2.0                  # [Nm] default Coulomb friction
      spring_stiffness: 0.0                 # [Nm/rad] default torsional spring
      viscous_damping: 0.05                 # [Nm s/rad] default viscous damping
    impedance:
      k_min: 0.0                            # [Nm/rad] lower stiffness bound of every joint
      d_min: 0.0                            # [Nm s/rad] lower damping bound of every joint
      k_max:
        WaistLat: 1500.0                    # [Nm/rad] stiffness upper bound of WaistLat
        WaistSag: 1500.0                    # [Nm/rad] stiffness upper bound of WaistSag
        WaistYaw: 1500.0                    # [Nm/rad] stiffness upper bound of WaistYaw
        ShSag: 1000.0                       # [Nm/rad] stiffness upper bound of ShSag
        ShLat: 1000.0                       # [Nm/rad] stiffness upper bound of ShLat
        ShYaw: 600.0                        # [Nm/rad] stiffness upper bound of ShYaw
        Elbj: 600.0                         # [Nm/rad] stiffness upper bound of Elbj
        ForearmPlate: 300.0                 # [Nm/rad] stiffness upper bound of ForearmPlate
        Wrj1: 300.0                         # [Nm/rad] stiffness upper bound of Wrj1
        Wrj2: 300.0                         # [Nm/rad] stiffness upper bound of Wrj2
        NeckYawj: 100.0                     # [Nm/rad] stiffness upper bound of NeckYawj
        NeckPitchj: 100.0                   # [Nm/rad] stiffness upper bound of NeckPitchj
      d_max:
        WaistLat: 40.0                      # [Nm s/rad] damping upper bound of WaistLat
        WaistSag: 40.0                      # [Nm s/rad] damping upper bound of WaistSag
        WaistYaw: 40.0                      # [Nm s/rad] damping upper bound of WaistYaw
        ShSag: 20.0                         # [Nm s/rad] damping upper bound of ShSag
        ShLat: 20.0                         # [Nm s/rad] damping upper bound of ShLat
        ShYaw: 12.0                         # [Nm s/rad] damping upper bound of ShYaw
        Elbj: 12.0                          # [Nm s/rad] damping upper bound of Elbj
        ForearmPlate: 5.0                   # [Nm s/rad] damping upper bound of ForearmPlate
        Wrj1: 5.0                           # [Nm s/rad] damping upper bound of Wrj1
        Wrj2: 5.0                           # [Nm s/rad] damping upper bound of Wrj2
        NeckYawj: 2.0                       # [Nm s/rad] damping upper bound of NeckYawj
        NeckPitchj: 2.0                     # [Nm s/rad] damping upper bound of NeckPitchj
      k_default:
        WaistLat: 800.0                     # [Nm/rad] initial stiffness of WaistLat
        WaistSag: 800.0                     # [Nm/rad] initial stiffness of WaistSag
        WaistYaw: 800.0                     # [Nm/rad] initial stiffness of WaistYaw
        ShSag: 200.0                        # [Nm/rad] initial stiffness of ShSag
        ShLat: 200.0                        # [Nm/rad] initial stiffness of ShLat
        ShYaw: 150.0                        # [Nm/rad] initial stiffness of ShYaw
        Elbj: 150.0                         # [Nm/rad] initial stiffness of Elbj
        ForearmPlate: 60.0                  # [Nm/rad] initial stiffness of ForearmPlate
        Wrj1: 60.0                          # [Nm/rad] initial stiffness of Wrj1
        Wrj2: 60.0                          # [Nm/rad] initial stiffness of Wrj2
        NeckYawj: 20.0                      # [Nm/rad] initial stiffness of NeckYawj
        NeckPitchj: 20.0                    # [Nm/rad] initial stiffness of NeckPitchj
      d_default:
        WaistLat: 15.0                      # [Nm s/rad] initial damping of WaistLat
        WaistSag: 15.0                      # [Nm s/rad] initial damping of WaistSag
        WaistYaw: 15.0                      # [Nm s/rad] initial damping of WaistYaw
        ShSag: 4.0                          # [Nm s/rad] initial damping of ShSag
        ShLat: 4.0                          # [Nm s/rad] initial damping of ShLat
        ShYaw: 3.0                          # [Nm s/rad] initial damping of ShYaw
        Elbj: 3.0                           # [Nm s/rad] initial damping of Elbj
        ForearmPlate: 1.0                   # [Nm s/rad] initial damping of ForearmPlate
        Wrj1: 1.0                           # [Nm s/rad] initial damping of Wrj1
        Wrj2: 1.0                           # [Nm s/rad] initial damping of Wrj2
        NeckYawj: 0.5                       # [Nm s/rad] initial damping of NeckYawj
        NeckPitchj: 0.5                     # [Nm s/rad] initial damping of NeckPitchj
    hand:
      default_grip_force: 40.0              # [N] grip force bound when SoftHandCommand.max_grip_force <= 0
      max_grip_force: 100.0                 # [N] upper bound on requested grip force
      time_constant: 0.15                   # [s] synergy first-order lag
      grasp_threshold: 0.6                  # synergy at/above which a grasp can be made
      release_threshold: 0.4                # synergy below which a grasp is released
      capture_distance: 0.02                # [m] max rim distance from the palm centre to grasp
      break_distance: 0.04                  # [m] grasp lost when its attachment points drift apart more
    walk:
      max_linear_velocity: 0.25             # [m/s] base speed limit
      max_linear_acceleration: 0.5          # [m/s^2] base acceleration limit
      max_angular_velocity: 0.6             # [rad/s] base yaw rate limit
      max_angular_acceleration: 1.5         # [rad/s^2] base yaw acceleration limit
      max_step_forward: 0.5                 # [m] larger |forward| per step is rejected
      max_step_lateral: 0.3                 # [m] larger |lateral| per step is rejected
      max_step_rotate: 0.8                  # [rad] larger |rotate| per step is rejected
    watchdog:
      command_timeout: 0.25                 # [s sim] no valid JointImpedanceCommand for this long: hold the measured posture compliantly; 0 = watchdog off
      hold_stiffness: 40.0                  # [Nm/rad] watchdog hold: K = min(commanded K, this), then clamped to the joint's bounds
      hold_damping: 4.0                     # [Nm s/rad] watchdog hold damping (clamped to the joint's bounds)
      resume_ramp: 0.5                      # [s sim] after a hold, and for the first command after a ResetWorld, the set-point moves from the held (fresh) pose to the command over this time (soft start); 0 = at once
    initial_posture:
      WaistLat: 0.0                         # [rad] initial position of WaistLat
      WaistSag: 0.0                         # [rad] initial position of WaistSag
      WaistYaw: 0.0                         # [rad] initial position of WaistYaw
      LShSag: 0.0                           # [rad] initial position of LShSag
      LShLat: 0.15                          # [rad] initial position of LShLat
      LShYaw: 0.0                           # [rad] initial position of LShYaw
      LElbj: -0.5                           # [rad] initial position of LElbj
      LForearmPlate: 0.0                    # [rad] initial position of LForearmPlate
      LWrj1: 0.0                            # [rad] initial position of LWrj1
      LWrj2: 0.0                            # [rad] initial position of LWrj2
      RShSag: 0.0                           # [rad] initial position of RShSag
      RShLat: -0.15                         # [rad] initial position of RShLat
      RShYaw: 0.0                           # [rad] initial position of RShYaw
      RElbj: -0.5                           # [rad] initial position of RElbj
      RForearmPlate: 0.0                    # [rad] initial position of RForearmPlate
      RWrj1: 0.0                            # [rad] initial position of RWrj1
      RWrj2: 0.0                            # [rad] initial position of RWrj2
      NeckYawj: 0.0                         # [rad] initial position of NeckYawj
      NeckPitchj: 0.0                       # [rad] initial position of NeckPitchj
