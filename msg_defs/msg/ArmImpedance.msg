# Impedance of one arm as planned and as realized. Part of ImpedanceState.

string frame_id                 # frame of the 6x6 matrices: "torso" (Reach/Disengage) or "left_hand"/"right_hand" (Rotate)
float64[36] desired_stiffness   # desired Cartesian stiffness, row-major, [N/m | N/rad ; Nm/m | Nm/rad]
float64[36] realized_stiffness  # realized Cartesian stiffness from q, K_J and the wrench (Chen & Kao 2000), row-major
float64[36] desired_damping     # desired Cartesian damping (Eq. 8), row-major [N s/m | Nm s/rad]
string[] joint_names            # the arm's joints
float64[] joint_stiffness       # commanded joint stiffness K_J [Nm/rad]
float64[] joint_damping         # commanded joint damping [Nm s/rad]
float64 tracking_error_x        # |x_d - x_m| along the hand x axis [m]
float64 stiffness_fit_error     # relative Frobenius error ||K_realized - K_desired|| / ||K_desired|| [-]
