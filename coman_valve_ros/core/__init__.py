"""The control core (paper Sec. III): pure modules, no rclpy. Frames and units: see README.md, section Architecture.

Modules (import them directly, e.g. ``from coman_valve_ros.core.clik import DualArmClik``):

* ``errors``: CoreError, ModelError, NonFiniteInput, UnreachableTarget, SingularConfiguration,
  InfeasibleStiffness.
* ``kinematics``: DualArmKinematics.from_urdf(path=None) - both 7-DOF arms in ``torso`` (Pinocchio);
  ArmChain - batched numpy FK + Jacobian of one arm (``kin.chains[arm].fk(q[N, 7])``).
* ``clik``: ClikGains, DualArmClik(kin, gains) - velocity / step / track (streaming CLIK with the SR inverse
  and the Chan & Dubey null-space gradient), solve / solve_batch (iterative, vectorised).
* ``trajectories``: quintic_profile, CartesianQuintic, ValveArc (paper Fig. 4), dual_quintic.
* ``grasp_planner``: ValveModel, plan_grasps -> GraspPlan (pre-grasp, grasp, release, disengage, arc),
  check_reachability, max_reachable_rotation.
* ``impedance``: Eq. (1) joint_stiffness_paper; Eqs. (2)-(5) end_effector_stiffness, rotate_jacobian;
  Eq. (6) StiffnessUpdateLaw; Eqs. (7)-(8) double_diagonalization, cartesian_damping, joint_damping;
  realized_stiffness / geometric_stiffness (Chen & Kao); joint_stiffness_realized / RealizedStiffnessQP
  (beyond the paper); plan_joint_impedance; ImpedancePlanner.cycle (both arms, one control period).
* ``cycle_kernel`` (+ ``_cycle_kernel.c``): the compiled numeric core of ImpedancePlanner.cycle, loaded with
  ctypes; ``impedance``'s numpy code is its reference and fallback (``ImpedanceConfig.backend``).
"""
