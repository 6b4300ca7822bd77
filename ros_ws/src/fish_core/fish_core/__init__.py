"""fishrig's pure-Python core (never imports rclpy): the paper's cells, reward, lags, simulated school,
Q-learner, policies, a readable reference simulation and a fast (numba) trainer; and the concepts more
than one package needs: calibration, atomic writes, image conversion, timing, topic names, provenance.

See docs/model-api.md for the reference of each module and ros_ws/src/fish_core/README.md for the
overview. ``fish_core.fast`` (numba) and ``fish_core.gym_env`` (gymnasium) are imported on demand,
not here.
"""

from .cells import (
    absolute_action,
    cell_centre_x,
    cell_of,
    heading_of,
    mirrored_action,
    reward,
    target_cell,
    target_point,
)
from .lag import lag_factor, lag_step
from .learner import QLearner, QTableError, load_q, save_q
from .params import (
    EVAL_STEPS,
    STATE_VARIANTS,
    STEP_PERIOD,
    AgentParams,
    ParameterError,
    SchoolParams,
    VirtualParams,
    step_period,
)
from .policies import (
    POLICIES,
    action_index,
    choose_action_index,
    displacement,
    heuristic_action,
    learned_action,
    random_action,
    stay_at_edge_action,
)
from .school import SchoolModel
from .virtual import VirtualFish

__all__ = [
    'AgentParams', 'SchoolParams', 'VirtualParams', 'ParameterError', 'STEP_PERIOD', 'step_period',
    'EVAL_STEPS', 'STATE_VARIANTS',
    'cell_of', 'cell_centre_x', 'target_cell', 'target_point', 'absolute_action', 'mirrored_action',
    'reward', 'heading_of', 'lag_step', 'lag_factor', 'SchoolModel', 'VirtualFish',
    'QLearner', 'QTableError', 'save_q', 'load_q',
    'POLICIES', 'heuristic_action', 'stay_at_edge_action', 'random_action', 'learned_action',
    'action_index', 'displacement', 'choose_action_index',
]
