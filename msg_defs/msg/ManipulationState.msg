# State of valveTurnModule, on /coman/manipulation/state (latched: transient-local, depth 1).
# States come in "-ing/-ed" pairs: idle, reaching/reached, grasping/grasped, rotating/rotated,
# releasing/released, disengaging/disengaged; plus disabled (switch stopped) and fault (safety stop).

std_msgs/Header header          # stamp [sim time]
string state                    # current state name
bool enabled                    # switch: true after "start", false after "stop"
string last_command             # last command or switch word received
bool last_command_accepted      # whether it was accepted
uint32 last_command_id          # command_id of that command (0: a switch word, or a command sent without one)
uint32 commands_received        # commands and switch words received since the node started [-]
string reason                   # human-readable reason when rejected or faulted; empty otherwise
float64 rotate_angle            # angle the next/current rotate will turn [rad]
float64 angle_turned            # total commanded valve angle completed so far by Rotate [rad]
float64 angle_turned_measured   # total valve turn measured by the hands on the rim (FK of the measured arms, grasp to release) [rad]
float64 rotate_progress         # angle of the current Rotate completed so far [rad]
uint32 cycles                   # completed Reach-Grasp-Rotate-Release-Disengage cycles [-]
bool valve_data_valid           # a confirmed ValveData is held
ValveData valve                 # the valve estimate in use (torso frame)
geometry_msgs/Pose[] grasp_poses  # the hands' planned grasp poses on the rim, torso frame [m]: left, then right
                                  # (empty: none planned since the start). Chosen in Reach, moved by a re-grasp.
