"""Bad parameters are refused with a message naming the parameter."""

import math

import pytest

from fish_core import AgentParams, ParameterError, SchoolParams, VirtualParams


@pytest.mark.parametrize('kwargs, name', [
    (dict(num_cells=1), 'num_cells'), (dict(num_cells=2.5), 'num_cells'), (dict(num_cells=True), 'num_cells'),
    (dict(dw_max=0), 'dw_max'), (dict(gamma=-0.1), 'gamma'), (dict(gamma=1.1), 'gamma'),
    (dict(alpha=0.0), 'alpha'), (dict(alpha=1.5), 'alpha'), (dict(gamma=math.nan), 'gamma'),
    (dict(state_variant='velocity'), 'state_variant'),
])
def test_agent_params_refused(kwargs, name):
    with pytest.raises(ParameterError, match=name):
        AgentParams(**kwargs)


@pytest.mark.parametrize('kwargs, name', [
    (dict(dt_max=0.0), 'dt_max'), (dict(dt_max=-1.0), 'dt_max'), (dict(theta=0.0), 'theta'),
    (dict(p_ignore=-0.01), 'p_ignore'), (dict(p_ignore=1.01), 'p_ignore'), (dict(dx_max=-0.2), 'dx_max'),
    (dict(dy_max=0.0), 'dy_max'), (dict(inv_tau_real=0.0), 'inv_tau_real'),
    (dict(dt_max=math.inf), 'dt_max'), (dict(theta='0.3'), 'theta'),
])
def test_school_params_refused(kwargs, name):
    with pytest.raises(ParameterError, match=name):
        SchoolParams(**kwargs)


def test_virtual_params_refused():
    with pytest.raises(ParameterError, match='inv_tau_virtual'):
        VirtualParams(inv_tau_virtual=-3.0)


def test_defaults_are_the_papers():
    a, s, v = AgentParams(), SchoolParams(), VirtualParams()
    assert (a.gamma, a.alpha, a.num_cells, a.dw_max) == (0.9, 0.1, 10, 2)
    assert (s.dt_max, s.theta, s.p_ignore, s.dx_max, s.dy_max, s.inv_tau_real) == \
        (3.0, 0.3, 0.6, 0.2, 0.2, 1.0)
    assert v.inv_tau_virtual == 3.0
    assert a.num_actions == 5 and list(a.actions) == [-2, -1, 0, 1, 2]
    assert a.q_shape == (10, 10, 5)
    assert AgentParams(state_variant='heading').q_shape == (10, 10, 2, 5)
    # edges of the valid ranges are accepted
    AgentParams(gamma=0.0, alpha=1.0, num_cells=2, dw_max=1)
    SchoolParams(p_ignore=0.0)
    SchoolParams(p_ignore=1.0)
