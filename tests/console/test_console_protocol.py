"""The console of a real protocol run: `tools/protocol --console` prints the console's URL with its
token, and the page (Debian's chromium, driven by Playwright) shows the phase, phase k of n, step k of
N and elapsed / time left exactly as the protocol published them on protocol/status (2 Hz); the
token is in no file of the run. A short sim protocol, paced at 3x so the page has a few phases to
look at; everything is compared with the status messages this test received itself."""

import json
import math
import re
import subprocess
import threading
import time
from pathlib import Path

import pytest
from helpers.browser import context, playwright
from helpers.graph import spin_until
from helpers.ports import free_port
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / 'runs' / 'test-artifacts' / 'console'
pytestmark = [pytest.mark.graph, pytest.mark.xdist_group('browser')]     # one browser graph at a time


def fmt_time(s):
    """The page's fmtTime (app.js): m:ss, '–' for none."""
    if s is None:
        return '–'
    s = math.floor(s + 0.5)        # JavaScript's Math.round (Python's round() rounds half to even)
    return f'{s // 60}:{s % 60:02d}'


def shown(page):
    """The protocol panel, read in one go (the page redraws it ten times a second)."""
    return page.evaluate("""() => Object.fromEntries(['p-phase', 'p-index', 'p-step', 'p-time', 'p-dir']
        .map((id) => [id, document.getElementById(id).textContent.trim()]))""")


def test_protocol_progress_on_the_console(rclpy_node, ros_domain_id, tmp_path):
    node = rclpy_node
    statuses = []
    # deep enough to keep every message between two spins (the publisher keeps only the newest)
    latched = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(String, '/protocol/status', lambda m: statuses.append(json.loads(m.data)),
                             latched)
    port = free_port()
    out = tmp_path / 'run'
    cmd = [str(ROOT / 'tools' / 'protocol'), '--config', 'sim', '--speedup', '6', '--no-warm-start',
           '--train-steps', '60', '--eval-steps', '16', '--rest-steps', '4', '--switch-every', '8',
           '--no-analysis', '--no-progress', '--console', '--set', f'fish_console.port={port}',
           '--domain-id', str(ros_domain_id), '--out', str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    lines = []
    try:
        url = None
        deadline = time.monotonic() + 120
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            m = re.search(r'protocol: console: open (http://127\.0\.0\.1:(\d+)/#token=(\S+))', line)
            if m:
                url, token = m.group(1), m.group(3)
        assert url and int(re.search(r':(\d+)/', url).group(1)) == port, ''.join(lines)
        reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
        reader.start()
        seen = []
        # the page opens as soon as the console answers, while the graph is still starting: on a loaded
        # machine Chromium and the console (nice 10) took 23 s to be live, by then the short run was in
        # its last phase
        with playwright() as pw, context(pw) as ctx:
            page = ctx.new_page()
            errors = []
            page.on('pageerror', lambda e: errors.append(str(e)))
            page.goto(url)
            page.wait_for_function("document.getElementById('conn').textContent === 'live'", timeout=60000)
            assert spin_until(node, lambda: any(s.get('step', 0) > 0 for s in statuses), 90), statuses[-3:]
            # look at the panel until it has shown two phases (or the run ends)
            deadline = time.monotonic() + 120
            while (len({s['p-phase'] for s in seen}) < 2 and proc.poll() is None
                   and time.monotonic() < deadline):
                spin_until(node, lambda: False, 0.3)
                panel = shown(page)
                if re.fullmatch(r'\d+ of \d+', panel['p-step']):
                    seen.append(panel)
                    if len(seen) == 3:
                        page.screenshot(path=str(ARTIFACTS / 'protocol.png'))
            assert not errors, errors
        assert len({s['p-phase'] for s in seen}) >= 2, seen
        end = time.monotonic() + 180
        while proc.poll() is None and time.monotonic() < end:     # every status, until the run ends
            spin_until(node, lambda: False, 0.2)
        spin_until(node, lambda: False, 1.0)
        # every panel shown is one status message as the protocol published it
        published = {(f"{s['phase']} ({s['mode']})", f"{s['index'] + 1} of {s['phases']}",
                      f"{s['step']} of {s['steps']}",
                      f"{fmt_time(s['elapsed_s'])} / {fmt_time(s['eta_s'])}",
                      f"run folder {s['run_dir']}") for s in statuses if s.get('steps')}
        for panel in seen:
            key = (panel['p-phase'], panel['p-index'], panel['p-step'], panel['p-time'], panel['p-dir'])
            assert key in published, (key, sorted(published)[:5])
        assert any(int(p['p-step'].split()[0]) > 0 for p in seen)
        assert proc.wait(180) == 0, ''.join(lines[-30:])
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(30)
    # the token went to the terminal only: no file of the run holds it
    assert not [p for p in out.rglob('*') if p.is_file() and token.encode() in p.read_bytes()]
