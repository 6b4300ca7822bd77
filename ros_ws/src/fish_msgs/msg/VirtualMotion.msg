# How the virtual group moves from header.stamp on (virtual_fish_display -> fish_sim, q_agent), published
# on virtual/motion whenever the law changes; in strict lockstep exactly once per agent step (and once
# at start), as the display's answer that it applied that step. Its centroid follows the paper's
# first-order lag towards a fixed target:
#   x(t) = x_target + (x0 - x_target) * exp(-inv_tau * (t - stamp))   (same for y)
# Viewport coordinates (x right, y down, [0, 1]).

std_msgs/Header header     # stamp: the instant the law starts (sim/ROS time of the step it answers; 0 = start); frame_id "viewport"
bool visible               # false: no virtual fish are shown (no_stimulus); the school never reacts
float64 x0                 # centroid at the stamp
float64 y0
float64 x_target           # target point the centroid moves towards
float64 y_target
float64 inv_tau            # 1/tau_virtual of the lag (1/s)
