# impedance_planner_node defaults (coman_valve_ros/nodes/impedance_planner_node.py PARAMETERS, whose defaults are
# ImpedanceConfig's and SafetyLimits'; test/test_foundation_parameters.py checks all three agree). Paper values: Sec. III-B and IV
# (200 N/m + 50 Nm/rad in torso for Reach/Disengage; [200 100 100] N/m + 50 Nm/rad in the hand frames
# for Rotate; xi = 0.7). Run: impedance_planner_node --ros-args --params-file config/impedance.yaml
impedance_planner_node:
  ros__parameters:
    use_sim_time: true
    mapping: realized                   # 'paper' (Eq. (1)/(5)) or 'realized' (fit of the realized stiffness)
    fit_weights: [1.0, 2.0, 2.0, 1.0, 1.0, 1.0]
      # realized fit's weights per direction of K_d's frame: translation x y z [-], rotation 1/L [1/m]
    fit_under_load: false               # realized fit under the measured contact load (off: issue 20's note)
    use_wrench: true                    # measured wrench in the realized stiffness (Chen & Kao)
    contact_wrench_only: true           # ... minus the weight below each F/T sensor (gravity-compensated)
    state_rate: 100.0                   # ImpedanceState rate [Hz] (sim time)
    idle_cycle_rate: 50.0               # whole cycles (safety checks) per second [Hz] while nothing is commanded
    keepalive: true                     # answer joint_states while nothing is commanded (lockstep)
    diagnostics_period: 1.0             # [s wall] /diagnostics period (cycle and ArmTargets rates, target age); 0 = off
    k_fixed: [200.0, 200.0, 200.0, 50.0, 50.0, 50.0]
      # Reach/Grasp/Release/Disengage/Hold stiffness, diagonal in torso [N/m x3, Nm/rad x3]
    k_rotate: [200.0, 100.0, 100.0, 50.0, 50.0, 50.0]
      # Rotate stiffness, diagonal in each hand frame, Eq. (2) [N/m x3, Nm/rad x3]
    k_joint_min: [2.0, 2.0, 0.6, 0.6, 0.2, 0.2, 0.2]
      # lower joint stiffness bound per arm joint, shoulder->wrist [Nm/rad] (bench_sim_joint_impedance_bounds, margin 2)
    k_joint_max: [1000.0, 1000.0, 600.0, 600.0, 300.0, 300.0, 300.0]
      # upper joint stiffness bound per arm joint (controller stability), shoulder->wrist [Nm/rad]
    xi: 0.7                             # damping ratio of Eq. (8) [-]
    d_joint_min: 0.0                    # lower joint damping bound [Nm s/rad]
    d_joint_max: 12.0                   # upper joint damping bound [Nm s/rad]
    max_modal_mass: 1000.0              # cap of the modal masses in Eq. (8) [kg]
    eps_x: 0.005                        # Eq. (6) dead band on e_x [m]
    c_x_per_s: 100000.0                 # Eq. (6) gain [N/m per m of e_x per s] (the paper's per-iteration c_x at 1 kHz: c_x_per_s/1000)
    k_x_max: 3000.0                     # Eq. (6) saturation of k_x_d [N/m]
    wrist_force_limit: 30.0             # fault above this wrist force along hand y or z [N]
    wrist_force_filter: 0.02            # low-pass time constant of the force check (after a 5-sample median) [s]
    effort_limit_fraction: 0.95         # fault when |effort| exceeds this fraction of the URDF limit [-]
    effort_limit_duration: 0.05         # how long the effort must exceed the limit to fault [s]
    target_timeout: 0.5                 # ArmTargets older than this: hold q_d with zero velocity [s] (sim time)
