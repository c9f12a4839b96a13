# Pisa/IIT SoftHand synergy commands for both hands. Published on /coman/hands/command.
# The single synergy input drives all fingers through an elastic coupling (the hand molds around objects).

std_msgs/Header header          # stamp [sim time]
float64 left_closure            # left synergy set-point [0..1], 0 = open, 1 = closed
float64 right_closure           # right synergy set-point [0..1]
float64 max_grip_force          # bound on each hand's grip force [N]; <= 0 keeps the simulator's default
