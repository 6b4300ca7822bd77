"""Policies of the paper: train (epsilon-greedy), learned (greedy on Q), heuristic pi-hat
(target w_real + lead, clipped to +-dw_max), stay_at_edge (+dw_max), no_stimulus (no virtual fish
shown), random (uniform over actions).

The ``*_action`` functions return the mirrored cell displacement dw (+ = towards the target);
``action_index(dw, params)`` / ``displacement(i, params)`` convert to and from Q-table indices.
``choose_action_index`` is the single dispatcher used by the reference runner and the gym env.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .params import AgentParams, ParameterError, UniformRNG

if TYPE_CHECKING:
    from .learner import QLearner

POLICIES = ('train', 'learned', 'stay_at_edge', 'heuristic', 'no_stimulus', 'random')
HEURISTIC_LEAD = 3


def check_policy(policy: str) -> str:
    if policy not in POLICIES:
        raise ParameterError(f'policy must be one of {", ".join(POLICIES)}, got {policy!r}')
    return policy


def action_index(dw: int, params: AgentParams) -> int:
    return int(dw) + params.dw_max


def displacement(index: int, params: AgentParams) -> int:
    return int(index) - params.dw_max


def heuristic_action(w_real: int, w_virtual: int, params: AgentParams, lead: int = HEURISTIC_LEAD) -> int:
    """Paper eq. sim-baseline: dw = clip(w_real + lead - w_virtual, -dw_max, +dw_max)."""
    d = int(w_real) + int(lead) - int(w_virtual)
    return min(max(d, -params.dw_max), params.dw_max)


def stay_at_edge_action(params: AgentParams) -> int:
    return params.dw_max


def random_action(rng: UniformRNG, params: AgentParams) -> int:
    """Uniform over displacements: one draw u -> index int(u * |A|)."""
    return displacement(int(rng.random() * params.num_actions), params)


def learned_action(learner: QLearner, state: tuple[int, ...]) -> int:
    """Greedy on the learner's Q (uniform tie-breaking)."""
    return displacement(learner.greedy(state), learner.params)


def choose_action_index(policy: str, state: tuple[int, ...], params: AgentParams,
                        rng: UniformRNG | None = None, learner: QLearner | None = None,
                        epsilon: float = 0.0, lead: int = HEURISTIC_LEAD) -> int | None:
    """Action index for ``policy`` in ``state`` (a tuple starting (w_real, w_virtual)); None for
    no_stimulus (nothing is displayed)."""
    if policy == 'train':
        if learner is None:
            raise ParameterError(f'policy {policy!r} needs a learner')
        return learner.select(state, epsilon)
    if policy == 'learned':
        if learner is None:
            raise ParameterError(f'policy {policy!r} needs a learner')
        return learner.greedy(state)
    if policy == 'heuristic':
        return action_index(heuristic_action(state[0], state[1], params, lead), params)
    if policy == 'stay_at_edge':
        return action_index(stay_at_edge_action(params), params)
    if policy == 'random':
        if rng is None:
            raise ParameterError(f'policy {policy!r} needs an rng')
        return int(rng.random() * params.num_actions)
    if policy == 'no_stimulus':
        return None
    raise ParameterError(f'policy must be one of {", ".join(POLICIES)}, got {policy!r}')
