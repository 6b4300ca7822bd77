"""The console with the agent running a PPO policy (q_agent policy:=ppo): a real headless Chromium
(Debian's package, driven by Playwright) opens the console of a running sim graph; where the page
shows Q(state, .) for the table it shows the policy's action probabilities, live from agent/policy
at each step, and the Q heat map is off (there is no table). Screenshot:
runs/test-artifacts/console/ppo_policy.png."""

import json
import time
import urllib.request
from pathlib import Path

import pytest
from helpers.browser import context, playwright
from helpers.ports import free_port
from helpers.ppo_policy import random_net

from fish_core.policy_net import save_policy
from fishrig_tools.graph import start_graph

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.graph, pytest.mark.xdist_group('browser'), pytest.mark.timeout(300)]
ARTIFACTS = ROOT / 'runs' / 'test-artifacts' / 'console'
TOKEN = 'browser-test-token-ppo-0123456789'


def test_the_page_shows_the_ppo_policys_probabilities(tmp_path):
    policy = save_policy(tmp_path / 'ppo_policy.npz', random_net(4).layers, {'source': 'test', 'seed': 4})
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    port, lines = free_port(), []
    overrides = {'q_agent.policy': 'ppo', 'q_agent.policy_file': str(policy), 'q_agent.mode': 'learned',
                 'fish_sim.speedup': 5.0}
    with start_graph('sim', log=lines.append, console={'port': port}, overrides=overrides,
                     env={'FISHRIG_CONSOLE_TOKEN': TOKEN}) as g:
        deadline = time.monotonic() + 60
        while not any('console: open' in line for line in lines) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert any('console: open' in line for line in lines), '\n'.join(lines[-30:])
        with playwright() as pw, context(pw) as ctx:
            page = ctx.new_page()
            errors = []
            page.on('pageerror', lambda e: errors.append(str(e)))
            page.goto(f'http://127.0.0.1:{port}/#token={TOKEN}')
            page.wait_for_function("document.getElementById('conn').textContent === 'live'", timeout=30000)
            page.wait_for_function("document.getElementById('q-title').textContent.startsWith('PPO')",
                                   timeout=60000)
            page.wait_for_function("document.getElementById('q-src').textContent.includes('step ')",
                                   timeout=60000)
            src = page.inner_text('#q-src')
            assert 'ppo_policy.npz' in src and 'MLP 21-8-5' in src, src
            assert page.is_disabled('#q-heat')
            # the bars: the most probable action in the highlight colour, the five labels with p
            lit = page.evaluate("""() => {
                const c = document.getElementById('qbars');
                const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                let n = 0;
                for (let i = 0; i < d.length; i += 4)
                  if (Math.abs(d[i] - 79) < 20 && Math.abs(d[i + 1] - 179) < 20
                      && Math.abs(d[i + 2] - 255) < 20) n++;
                return n; }""")
            assert lit > 50
            state = page.evaluate('() => live.state.policy')
            assert len(state['probabilities']) == 5 and abs(sum(state['probabilities']) - 1) < 1e-3
            url = f'http://127.0.0.1:{port}/api/qtable'
            view = json.loads(urllib.request.urlopen(url, timeout=10).read())
            assert view['table']['kind'] == 'ppo' and view['table']['layers'] == [21, 8, 5]
            page.screenshot(path=str(ARTIFACTS / 'ppo_policy.png'))
            assert not errors, errors
        dead = g.check()
        assert not dead, '\n'.join(p.report() for p in dead)
