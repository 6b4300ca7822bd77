"""tools/protocol --attach: the protocol on a graph that is already running (`tools/graph rig --console`
holds the camera, so a second graph cannot start); the console starts it this way.

Nothing is started or stopped here: the phases go through q_agent/set_mode as always, the bags are
the protocol's own (fishrig_tools.phase_bag), the analysis runs at the end. What a graph start would
set is the running graph's own: the ROS domain (inherited, never a random one), the agent's Q table
(its q_table or checkpoint at its start: the warm start is whatever the graph was given), its epsilon
schedule (train_steps) and the sim's seed and speed-up. Start-up options that cannot apply are refused."""

from __future__ import annotations

import os
from types import SimpleNamespace

from .cli import UsageError

# option -> its parser default: a value other than that has no meaning on a running graph
REFUSED = {'resume': None, 'console': False, 'speedup': None, 'set': [], 'seed': 0, 'p_ignore': 0.6,
           'warm_start': None, 'warm_start_steps': None, 'warm_start_p': None,
           'warm_start_switch_every': None, 'domain_id': 'auto'}
WARM_START = {'how': "the running agent's own Q table (--attach: its q_table or checkpoint at start)"}


def check_attach(args) -> None:
    """UsageError naming the first option --attach cannot honour."""
    for name, default in REFUSED.items():
        if getattr(args, name, default) not in (default, None):
            flag = '--' + name.replace('_', '-')
            raise UsageError(f'{flag}: not with --attach (the running graph has its own: give it to '
                             'tools/graph; the run joins the graph in $ROS_DOMAIN_ID)')


def attach_domain(environ=os.environ) -> int:
    """The running graph's domain: $ROS_DOMAIN_ID as inherited (0 if unset, as ROS)."""
    return int(environ.get('ROS_DOMAIN_ID') or 0)


class AttachedGraph:
    """The GraphAdapter interface for a graph this process did not start: the graph's own supervision
    looks after its processes (a node that is gone shows here as a stall), so .dead() is always [],
    there are no supervision events to collect, and .stop() stops nothing."""

    def __init__(self):
        self.h = SimpleNamespace(console_url=None, on_event=None)
        self.events = []

    def dead(self):
        return []

    def stop(self):
        return {}
