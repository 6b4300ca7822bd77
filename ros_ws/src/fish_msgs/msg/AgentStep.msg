# One decision step of the q_agent node, published on /agent/step (one message per step).
# Positions are viewport coordinates: x in [0, 1] to the right, y in [0, 1] down (paper section 2.3).
# Cells are in the paper's MIRRORED frame: cell num_cells-1 is always the target end, cell 0 the far end.

std_msgs/Header header     # stamp: ROS-clock stamp of the /school/centroid message the step was taken on; frame_id: "viewport"
uint64 step                # step index n, counted from 0 since the agent started (only steps actually taken)
uint64 episode_step        # index of this step within the current mode phase (reset when the mode changes)
string mode                # policy in force: train | learned | stay_at_edge | heuristic | no_stimulus | random
int8 direction             # target direction: +1 = guiding right (towards x = 1), -1 = guiding left (towards x = 0)
uint8 num_cells            # W, number of cells across the viewport
int8 w_real                # cell of the real-school centroid, mirrored frame, in [0, num_cells-1]
int8 w_virtual             # cell of the virtual group used as state, mirrored frame; -1 when no virtual fish exist (no_stimulus)
int8 action                # chosen cell displacement delta_w, mirrored frame (+ = towards the target), in [-dw_max, dw_max]
int8 action_absolute       # the same displacement in absolute cells (+ = right), as published on /agent/action
int8 w_target              # target cell after clipping to [0, num_cells-1], mirrored frame; -1 in no_stimulus
float64 x_target           # target point x (viewport) = centre of the target cell in absolute coordinates; NaN in no_stimulus
float64 y_target           # target point y (viewport) = y of the real-school centroid; NaN in no_stimulus
float32 reward             # r_n of the paper for the current observation: 2(x_real-0.5) right, 2(0.5-x_real) left; in [-1, 1]
float32 epsilon            # exploration probability used for this step's action (0 for greedy and fixed policies)
bool learned               # true when the Q table was updated on this step (train mode, previous step valid)
float64 x_real             # real-school centroid x (viewport, [0, 1])
float64 y_real             # real-school centroid y (viewport, [0, 1])
float64 x_virtual          # measured virtual-group centroid x (viewport); NaN when unknown or no virtual fish
float64 y_virtual          # measured virtual-group centroid y (viewport); NaN when unknown or no virtual fish
float64 q_max              # max_a Q(s, a) for this step's state (0 when the mode uses no Q table)
