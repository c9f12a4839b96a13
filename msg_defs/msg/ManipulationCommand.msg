# A manipulation primitive for valveTurnModule, on /coman/manipulation/command (paper's command:i port).

string REACH=reach
string GRASP=grasp
string ROTATE=rotate
string RELEASE=release
string DISENGAGE=disengage

std_msgs/Header header          # stamp [sim time]
string command                  # one of the constants above; anything else is rejected with a reason
float64 angle                   # rotation angle for "rotate" [rad], right-handed about the valve axis
                                # (ValveData z). 0 keeps the last angle (default from parameters).
uint32 command_id               # chosen by the sender (0 = none): echoed in ManipulationState.last_command_id, so a
                                # sender tells the answer to its own command from an earlier, latched one
