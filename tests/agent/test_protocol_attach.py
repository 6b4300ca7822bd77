"""tools/protocol --attach (the console's protocol runs): the options a graph start would take are
refused with one line naming the option; the domain is the running graph's, never a random one."""

import pytest

from fishrig_tools.cli import UsageError
from fishrig_tools.protocol import build_parser, check_args
from fishrig_tools.protocol_attach import AttachedGraph, attach_domain


def args(*argv):
    return build_parser().parse_args(['--attach', '--config', 'rig', *argv])


def test_attach_takes_the_protocol_options():
    check_args(args('--protocol', 'config/protocol/paper.yaml', '--out', 'runs/x', '--steps-scale', '0.1',
                    '--no-progress', '--namespace', 'tank2', '--stall-timeout', '60'))


@pytest.mark.parametrize('extra,flag', [
    (['--seed', '3'], '--seed'), (['--speedup', 'max'], '--speedup'), (['--console'], '--console'),
    (['--set', 'q_agent.mode=train'], '--set'), (['--warm-start', 'q.npz'], '--warm-start'),
    (['--p-ignore', '0.3'], '--p-ignore'), (['--domain-id', '7'], '--domain-id'),
    (['--resume', 'runs/x'], '--resume'),
])
def test_attach_refuses_what_the_running_graph_has_its_own_of(extra, flag):
    with pytest.raises(UsageError) as err:
        check_args(args(*extra))
    assert str(err.value).startswith(f'{flag}: not with --attach')


def test_the_domain_is_inherited_and_nothing_is_stopped():
    assert attach_domain({'ROS_DOMAIN_ID': '42'}) == 42 and attach_domain({}) == 0
    g = AttachedGraph()
    assert g.dead() == [] and g.stop() == {} and g.events == [] and g.h.console_url is None
