# Output of impedance_planner_node on /coman/impedance/state (paper Sec. III-B, Figs. 7-10).

std_msgs/Header header          # stamp [sim time]
string phase                    # ArmTargets phase in effect
string mapping                  # "paper" (diagonal fit of Eq. 1/5) or "realized" (fit of the realized stiffness)
ArmImpedance left
ArmImpedance right
float64 e_x                     # Eq. (6): max over both hands of |x_d - x_m| along hand x [m]
float64 k_x_d                   # stiffness along hand x [N/m]: Eq. (6)'s k_x in rotate, the fixed profile's otherwise
bool adapting                   # true when e_x > eps_x and k_x_d < k_x_max in this cycle
