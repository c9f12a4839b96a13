# Joint impedance set-points for the robot's DSP-like joint controllers (1 kHz in sim_node):
#   tau = K (q_d - q) + D (qd_d - qd) + tau_ff + g(q)
# Published on /coman/joint_impedance_cmd. All arrays have the length of `name`; joints not named keep
# their last command. Values out of the controller's bounds are clamped by the receiver (and reported).

std_msgs/Header header          # stamp [sim time]; frame_id unused
string[] name                   # joint names as in the URDF (e.g. "RShSag", "LElbj")
float64[] position              # desired position q_d [rad]
float64[] velocity              # desired velocity qd_d [rad/s]
float64[] stiffness             # joint stiffness K [Nm/rad]
float64[] damping               # joint damping D [Nm s/rad]
float64[] effort                # feed-forward torque tau_ff [Nm] (gravity is compensated by the controller)
