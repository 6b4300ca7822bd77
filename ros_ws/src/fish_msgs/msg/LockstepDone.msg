# Strict lockstep handshake (fish_sim strict_lockstep): a participant says it has done what it does for
# the step boundary at header.stamp, so the simulated clock may move past it. Published on lockstep/done
# (reliable, transient local: a participant's start-up answer, stamp 0, reaches a sim that joins later).

std_msgs/Header header     # stamp: the step boundary answered (0 = ready to start)
string participant         # who answers: protocol (its phase switches are in), agent (no step at this boundary)
