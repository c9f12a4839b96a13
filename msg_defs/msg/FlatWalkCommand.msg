# The paper's flatWalk command: a planar displacement of the robot, executed as a sequence of steps.
# Published on /coman/walk/command. All three zero = stop (always honoured).

std_msgs/Header header          # frame_id: "base" (robot-relative, the default when empty)
float64 forward                 # along the base x axis [m]
float64 lateral                 # along the base y axis (left positive) [m]
float64 rotate                  # in place about the vertical axis (counter-clockwise positive) [rad]
