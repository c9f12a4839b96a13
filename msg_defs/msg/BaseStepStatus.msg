# Progress of the walking base, sim_node -> walking_node on /coman/base/step_status.

uint8 ACCEPTED=0
uint8 EXECUTING=1
uint8 DONE=2
uint8 REJECTED=3
uint8 ABORTED=4

std_msgs/Header header          # stamp [sim time]
uint32 step_id                  # id of the step this status is about
uint8 status                    # one of the constants above
string reason                   # why a step was rejected or aborted; empty otherwise
float64 forward_done            # executed displacement of this step so far, base x [m] (leg odometry)
float64 lateral_done            # executed displacement of this step so far, base y [m]
float64 rotate_done             # executed rotation of this step so far [rad]
