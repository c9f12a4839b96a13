# Simulator ground truth of the valve. For tests and benchmarks ONLY: no node of the robot subscribes to
# the /coman/sim/ground_truth/ topics.

std_msgs/Header header          # frame_id "world"; stamp [sim time]
bool present                    # false when the valve was removed from the world
geometry_msgs/Pose pose         # valve hub pose in world [m]; z axis = rotation axis, out of the face
float64 radius                  # rim radius [m]
float64 angle                   # valve joint angle since the last reset [rad], right-handed about pose z
float64 velocity                # valve joint velocity [rad/s]
float64 friction_torque         # Coulomb friction torque of the valve joint [Nm]
float64 spring_stiffness        # torsional spring [Nm/rad]
float64 viscous_damping         # viscous damping [Nm s/rad]
