# State of walking_node, on /coman/walk/state (latched: transient-local).

string IDLE=idle
string WALKING=walking
string DONE=done
string REJECTED=rejected
string STOPPED=stopped

std_msgs/Header header          # stamp [sim time]
string state                    # one of the constants above
string reason                   # why a command was rejected / a walk stopped; empty otherwise
FlatWalkCommand goal            # the command being (or last) executed
uint32 steps_taken              # steps completed for this goal [-]
uint32 steps_planned            # steps planned for this goal [-]
float64 remaining_forward       # [m] still to walk, base x
float64 remaining_lateral       # [m] still to walk, base y
float64 remaining_rotate        # [rad] still to turn
