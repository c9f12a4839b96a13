# One step of the walking base, walking_node -> sim_node on /coman/base/step.
# The simulator moves the base by this planar displacement (expressed in the base frame at the start of
# the step) over `duration`, within its own velocity/acceleration limits, animating the legs.

std_msgs/Header header          # stamp [sim time]
uint32 step_id                  # increasing id chosen by the sender; echoed in BaseStepStatus
float64 forward                 # [m], base x
float64 lateral                 # [m], base y (left positive)
float64 rotate                  # [rad], about base z
float64 duration                # [s] desired step time; the simulator lengthens it to respect its limits
bool stop                       # true: abort the current step and stand still (other fields ignored)
