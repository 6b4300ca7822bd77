"""The console watches a replayed run like a live one (issue 13's leftover): a short `sim` run is
recorded with tools/record (through tools/graph's API), then replayed with `tools/play BAG --clock`
into a console that runs on its own; the steps the console sends its pages over the websocket, and
its live state, are the bag's steps: same step numbers in order, same modes and x values, none lost,
no boundary counted as missed. (The bag has no images: camera overlays are not part of this.)"""

import json
import math
import threading
import time
from pathlib import Path

import pytest
import websockets.sync.client as wsc
from helpers.ports import free_port

from fishrig_tools import bagio
from fishrig_tools.graph import start_graph

ROOT = Path(__file__).resolve().parents[2]
TOKEN = 'replay-test-token-0123456789'
pytestmark = pytest.mark.graph


def record_a_short_run(bag, steps=40):
    """A paced sim run (10x) recorded until the bag holds ``steps`` agent steps; returns them."""
    lines = []
    with start_graph('sim', overrides={'fish_sim.speedup': 10.0, 'q_agent.mode': 'train'},
                     record_dir=bag, log=lines.append) as g:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            time.sleep(1.0)
            dead = g.check()
            assert not dead, '\n'.join(p.report() for p in dead)
            try:
                n = sum(1 for _ in bagio.read_bag(bag).deserialize('/agent/step'))
            except Exception:            # the first flush has not happened yet
                n = 0
            if n >= steps:
                break
    got = [m for _, m in bagio.read_bag(bag).deserialize('/agent/step')]
    assert len(got) >= steps, f'{len(got)} steps recorded\n' + '\n'.join(lines[-20:])
    return got


class Page:
    """What a browser page gets over the console's websocket: every 'steps' message and the states."""

    def __init__(self, ws):
        self.steps, self.states = [], []
        self.ws = ws
        self.ws.send(json.dumps({'type': 'subscribe', 'channels': []}))
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        try:
            for msg in self.ws:
                if isinstance(msg, str):
                    data = json.loads(msg)
                    if data.get('type') == 'steps':
                        self.steps.extend(data['steps'])
                    elif data.get('type') == 'state':
                        self.states.append(data)
        except Exception:                # closed at the end of the test
            pass

    def close(self):
        self.ws.close()
        self.thread.join(5)


def same_x(shown, recorded):
    """JSON has no NaN: an x the step does not have (no virtual fish shown yet) reaches the page as null."""
    if math.isnan(recorded):
        return shown is None
    return shown == pytest.approx(recorded, abs=1e-12)


def test_the_console_shows_a_replayed_recording_as_it_was(processes, tmp_path):
    bag = tmp_path / 'bag'
    recorded = record_a_short_run(bag)
    port = free_port()
    console = processes.ros2_run('fish_console', 'console_node',
                                 params={'port': port, 'use_sim_time': 'true', 'step_period': 1.0},
                                 env={'FISHRIG_CONSOLE_TOKEN': TOKEN})
    console.wait_for_output('console: open', timeout=40)
    ws = wsc.connect(f'ws://127.0.0.1:{port}/ws', origin=f'http://127.0.0.1:{port}', open_timeout=20)
    with ws:
        page = Page(ws)
        _watch_the_replay(processes, bag, recorded, page)
        page.close()
    assert console.stop() == 0 and 'Traceback' not in console.output, console.output


def _watch_the_replay(processes, bag, recorded, page):
    """tools/play --clock into the console; what the page got, compared with the bag."""
    play = processes.start([str(ROOT / 'tools' / 'play'), str(bag), '--clock', '--rate', '5',
                            '--no-progress', '--topics', '/agent/step', '/agent/reward',
                            '/school/centroid',
                            '/virtual/centroid', '--wait-for-subscribers', '60'], name='tools/play')
    assert play.proc.wait(180) == 0, play.output
    last = recorded[-1].step
    deadline = time.monotonic() + 30
    while not (page.steps and page.steps[-1]['step'] == last) and time.monotonic() < deadline:
        time.sleep(0.2)
    by_step = {m.step: m for m in recorded}
    got = page.steps
    assert [s['step'] for s in got] == [m.step for m in recorded], 'steps lost, added or out of order'
    for s in got:
        m = by_step[s['step']]
        assert s['mode'] == m.mode and s['direction'] == m.direction
        assert same_x(s['x_real'], m.x_real) and same_x(s['x_virtual'], m.x_virtual), (s, m)
    # the live state: the bag's last step, its values, nothing missed
    deadline = time.monotonic() + 10
    while not (page.states and (page.states[-1]['step'] or {}).get('step') == last):
        assert time.monotonic() < deadline, page.states[-1:] if page.states else 'no state'
        time.sleep(0.2)
    st = page.states[-1]
    assert st['step']['x_real'] == pytest.approx(recorded[-1].x_real, abs=1e-12)
    assert st['step']['mode'] == recorded[-1].mode
    assert st['health']['missed_boundaries'] == 0 and st['health']['steps_seen'] == len(recorded)
