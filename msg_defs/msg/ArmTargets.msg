# Desired motion of both arms, manipulation_node -> impedance_planner_node on /coman/manipulation/arm_targets.
# Streams at the manipulation control rate; the planner adds stiffness/damping (paper Eqs. 1-8) and sends
# JointImpedanceCommand to the robot.

string PHASE_HOLD=hold
string PHASE_REACH=reach
string PHASE_GRASP=grasp
string PHASE_ROTATE=rotate
string PHASE_RELEASE=release
string PHASE_DISENGAGE=disengage

std_msgs/Header header          # frame_id "torso"; stamp [sim time]
string phase                    # one of the PHASE_* constants: selects the stiffness profile
string[] joint_names            # arm joints (both arms) of position/velocity
float64[] position              # CLIK joint set-points q_d [rad]
float64[] velocity              # CLIK joint velocities qd_d [rad/s]
geometry_msgs/Pose left_hand    # desired left hand pose in torso [m]; during rotate x = rim tangent,
geometry_msgs/Pose right_hand   # z = into the valve face (paper Fig. 4); same for the right hand
bool reset_stiffness_adaptation # true on the first message of a new Rotate: restart k_x_d at its initial value
