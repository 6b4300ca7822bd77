"""The console as a person meets it: a real headless Chromium (Debian's package, driven by Playwright)
opens the console of a running sim-image graph (tools/graph's API with the console added, every node
its own `ros2 run` process): the page loads, live values follow the topics, overlay toggles work, a
mode switch with the token reaches /agent/step and one without it is refused, and the automatic ArUco
calibration recovers the simulated rig's known maps. Screenshots: runs/test-artifacts/console/."""

import json
import shutil
import threading
import time
from pathlib import Path

import pytest
import rclpy
from helpers.browser import context, playwright
from helpers.ports import free_port
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from fish_core.calibration import load_calibration
from fish_core.study import ensure_warm_start_q
from fish_msgs.msg import AgentStep
from fishrig_tools.graph import start_graph

ROOT = Path(__file__).resolve().parents[2]

# the browser journeys each run a camera-sized graph and a Chromium: one at a time (scripts/test's
# --dist loadgroup puts a group on one worker), or two of them starve each other on 2 cores
pytestmark = [pytest.mark.graph, pytest.mark.xdist_group('browser')]
ARTIFACTS = ROOT / 'runs' / 'test-artifacts' / 'console'
TOKEN = 'browser-test-token-0123456789'
CAL = load_calibration(ROOT / 'config' / 'calibration.yaml')


class StepWatcher:
    """/agent/step as the test sees it (its own rclpy node, spun in a thread)."""

    def __init__(self):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node('console_browser_test', context=self.ctx)
        self.steps = {}
        self.last = None
        self.node.create_subscription(AgentStep, '/agent/step', self._on, 50)
        # what tools/protocol publishes while it runs (reliable, transient local, depth 1)
        self.status = self.node.create_publisher(
            String,
            '/protocol/status',
            QoSProfile(
                depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
            ),
        )
        self.status_msg = None
        self.node.create_timer(0.5, lambda: self.status_msg and self.status.publish(self.status_msg))  # ~2 Hz
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while self.ctx.ok():
            try:
                self.ex.spin_once(timeout_sec=0.1)
            except Exception:  # context shut down
                return

    def _on(self, m):
        self.steps[int(m.step)] = m
        self.last = m

    def wait(self, pred, timeout, what):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.last is not None and pred(self.last):
                return self.last
            time.sleep(0.1)
        raise AssertionError(
            f'{what}: not seen on /agent/step within {timeout} s '
            f'(last: {self.last.mode if self.last else None})'
        )

    def close(self):
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)
        self.thread.join(2)


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('console')
    cal_file = tmp / 'calibration.yaml'
    shutil.copy(ROOT / 'config' / 'calibration.yaml', cal_file)
    bg_file = tmp / 'background.png'  # never the checkout's own files
    shutil.copy(ROOT / 'config' / 'sim' / 'background.png', bg_file)
    lut_file = tmp / 'classifier_lut.npz'
    shutil.copy(ROOT / 'config' / 'sim' / 'classifier_lut.npz', lut_file)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    q_file = tmp / 'q_warm.npz'
    ensure_warm_start_q(q_file, p=0.6, N=20000, seed=0)  # the agent's table, which the page shows
    port = free_port()
    lines = []
    console = {
        'port': port,
        'calibration_file': str(cal_file),
        'background_file': str(bg_file),
        'lut_file': str(lut_file),
        'record_dir': str(tmp / 'rec'),
    }
    # the token as tools/graph gives it: in the console's environment, never as a parameter
    with start_graph(
        'sim-image',
        log=lines.append,
        console=console,
        overrides={'q_agent.q_table': str(q_file)},
        env={'FISHRIG_CONSOLE_TOKEN': TOKEN},
    ) as g:
        watcher = StepWatcher()
        try:
            watcher.wait(lambda m: True, 90, "the graph's first step")
            deadline = time.monotonic() + 30
            while not any('console: open' in line for line in lines) and time.monotonic() < deadline:
                time.sleep(0.2)
            assert any('console: open' in line for line in lines), '\n'.join(lines[-30:])
            assert g.console_url == f'http://127.0.0.1:{port}/#token={TOKEN}'
            assert not any(TOKEN in line for line in lines), 'the token reached the logs'
            with playwright() as pw, context(pw) as ctx:
                yield {
                    'url': f'http://127.0.0.1:{port}/',
                    'ctx': ctx,
                    'pw': pw,
                    'steps': watcher,
                    'graph': g,
                    'cal_file': cal_file,
                    'bg_file': bg_file,
                    'lut_file': lut_file,
                    'lines': lines,
                }
        finally:
            watcher.close()
            dead = g.check()
            assert not dead, '\n'.join(p.report() for p in dead)


def open_page(rig, with_token=True):
    page = rig['ctx'].new_page()
    errors = []
    page.on('pageerror', lambda e: errors.append(str(e)))
    page.on('dialog', lambda d: d.accept())
    page.goto(rig['url'] + (f'#token={TOKEN}' if with_token else ''))
    page.wait_for_function("document.getElementById('conn').textContent === 'live'", timeout=30000)
    page.errors = errors
    return page


def open_setup_tab(rig):
    """The page on its setup tab, once the camera and mask views have painted."""
    page = open_page(rig)
    page.click("header nav button[data-tab='setup']")
    page.wait_for_function(
        'window.fishrigStats.painted.mask + window.fishrigStats.painted.camera > 3', timeout=30000
    )
    return page


def close_once_the_loop_goes_on(rig, page, what):
    """After a write the loop goes on (three more steps) and the page had no error; then it is closed."""
    n0 = rig['steps'].last.step
    rig['steps'].wait(lambda m: m.step >= n0 + 3, 40, what)
    assert not page.errors, page.errors
    page.close()


def text(page, id_):
    return page.inner_text('#' + id_).strip()


def count_pixels(page, canvas, rgb, tol=40):
    """Pixels of the canvas within tol of rgb (each channel)."""
    return page.evaluate(
        """([id, rgb, tol]) => {
        const c = document.getElementById(id);
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4)
          if (Math.abs(d[i] - rgb[0]) <= tol && Math.abs(d[i + 1] - rgb[1]) <= tol
              && Math.abs(d[i + 2] - rgb[2]) <= tol) n++;
        return n; }""",
        [canvas, rgb, tol],
    )


def test_page_runs_under_its_own_content_security_policy(rig):
    """No eval, no inline script or style: the page goes live with its CSP enforced."""
    with context(rig['pw'], bypass_csp=False) as ctx:
        page = ctx.new_page()
        violations = []
        page.on(
            'console', lambda m: violations.append(m.text) if 'Content Security Policy' in m.text else None
        )
        page.on('pageerror', lambda e: violations.append(str(e)))
        page.goto(rig['url'])
        page.wait_for_selector('#conn.ok', timeout=30000)
        page.wait_for_selector('#h-nodes span', timeout=30000)
        assert page.inner_text('#conn') == 'live'
        assert not violations, violations


def test_live_values_follow_the_topics(rig):
    rig['steps'].status_msg = String(
        data=json.dumps(
            {
                'phase': 'learned',
                'mode': 'learned',
                'index': 1,
                'phases': 4,
                'step': 42,
                'steps': 900,
                'elapsed_s': 412.0,
                'eta_s': 1290.0,
                'run_dir': 'runs/protocol-sim-image',
                'config': 'sim-image',
            }
        )
    )
    page = open_page(rig)
    page.wait_for_function('window.fishrigStats.painted.camera > 5', timeout=30000)
    seen, xs = set(), set()
    deadline = time.monotonic() + 60
    while len(seen) < 4 and time.monotonic() < deadline:
        if text(page, 'a-step') != '–':
            seen.add(int(text(page, 'a-step')))
            xs.add(text(page, 'a-xreal'))
        time.sleep(0.3)
    assert len(seen) >= 4, f'the step shown did not move: {seen}'
    assert len(xs) >= 3, f'x_real shown did not change as the school moved: {xs}'
    # the shown step is one the agent published, with its values
    n = int(text(page, 'a-step'))
    shown_x = float(text(page, 'a-xreal'))
    latest = max(rig['steps'].steps)
    assert latest - 3 <= n <= latest + 1
    msg = rig['steps'].steps.get(n)
    if msg is not None and text(page, 'a-step') == str(n):
        assert shown_x == pytest.approx(msg.x_real, abs=2e-3)
    assert text(page, 'a-mode') == rig['steps'].last.mode
    # the time series has the steps drawn: x_real's colour on the series canvas
    assert count_pixels(page, 'series', (42, 140, 255), 25) > 50
    # the camera canvas shows a real frame (not one colour) and the health table has live rates
    assert count_pixels(page, 'cam', (220, 230, 240), 30) > 50000
    assert float(page.inner_text("#h-topics tr[data-t='camera/image_raw'] td:nth-child(2)")) > 0
    assert 'fish_tracker' in page.inner_text('#h-nodes')
    # protocol progress and the agent's Q values: its newest file, the checkpoint it writes when it
    # starts (the warm-start table it loaded) and every checkpoint_every steps
    page.wait_for_function("document.getElementById('p-step').textContent === '42 of 900'", timeout=15000)
    assert text(page, 'p-index') == '2 of 4' and text(page, 'p-time') == '6:52 / 21:30'
    page.wait_for_function(
        "document.getElementById('q-src').textContent.includes('q_checkpoint.npz')", timeout=60000
    )
    page.click('#q-heat')
    page.wait_for_selector('#q-dialog[open]')
    page.screenshot(path=str(ARTIFACTS / 'q_table.png'))
    page.click('#q-dialog button')
    page.wait_for_timeout(1500)
    page.screenshot(path=str(ARTIFACTS / 'run.png'))
    assert not page.errors, page.errors
    page.close()


def test_overlay_toggles(rig):
    page = open_page(rig)
    page.wait_for_function('window.fishrigStats.painted.camera > 3', timeout=30000)
    yellow = (255, 212, 0)
    page.wait_for_timeout(500)
    assert count_pixels(page, 'cam', yellow, 30) > 500  # viewport outline on
    page.uncheck("#cam-toggles input[data-layer='viewport']")
    page.wait_for_timeout(800)
    assert count_pixels(page, 'cam', yellow, 30) < 20
    page.check("#cam-toggles input[data-layer='grid']")
    before = page.evaluate('window.fishrigStats.received.mask')
    page.check("#cam-toggles input[data-layer='mask']")
    page.wait_for_function(f'window.fishrigStats.received.mask > {before + 3}', timeout=30000)
    page.wait_for_function(
        "document.getElementById('cam-info').textContent.includes('tracker mask')", timeout=10000
    )
    # the tracker's colours on the frame: step-3 red (real fish) or step-1 blue (virtual fish); the
    # school can be at the edge of the view for a moment, so look for a while
    deadline = time.monotonic() + 30
    while count_pixels(page, 'cam', (255, 0, 0), 60) + count_pixels(page, 'cam', (0, 128, 255), 60) < 30:
        assert time.monotonic() < deadline, 'no mask colours on the camera canvas'
        page.wait_for_timeout(500)
    page.check("#cam-toggles input[data-layer='viewport']")
    page.wait_for_timeout(1000)
    page.screenshot(path=str(ARTIFACTS / 'run_mask_grid.png'))
    page.uncheck("#cam-toggles input[data-layer='mask']")
    page.wait_for_timeout(2000)
    assert 'tracker mask' not in text(page, 'cam-info')
    assert not page.errors, page.errors
    page.close()


def test_mode_switch_with_and_without_the_token(rig):
    steps = rig['steps']
    locked = open_page(rig, with_token=False)
    assert text(locked, 'access') == 'read-only'
    page = open_page(rig)
    page.wait_for_function(
        "document.getElementById('access').textContent === 'control unlocked'", timeout=10000
    )
    page.select_option('#c-mode', 'stay_at_edge')
    page.click('#c-apply')
    steps.wait(lambda m: m.mode == 'stay_at_edge', 30, 'stay_at_edge after the switch with the token')
    page.wait_for_function("document.getElementById('a-mode').textContent === 'stay_at_edge'", timeout=15000)
    # the same from the page without the token: refused, the agent stays where it is
    locked.select_option('#c-mode', 'no_stimulus')
    locked.click('#c-apply')
    locked.wait_for_function(
        "document.getElementById('toast').textContent.includes('refused (403)')", timeout=10000
    )
    locked.screenshot(path=str(ARTIFACTS / 'refused_without_token.png'))
    n0 = steps.last.step
    steps.wait(lambda m: m.step >= n0 + 4, 40, 'four more steps')
    assert all(m.mode == 'stay_at_edge' for k, m in steps.steps.items() if k > n0)
    # direction: guide left with the token
    page.click('#c-left')
    steps.wait(lambda m: m.direction == -1, 30, 'direction -1 after guide left')
    page.select_option('#c-mode', 'learned')
    page.click('#c-apply')
    steps.wait(lambda m: m.mode == 'learned', 30, 'learned again')
    assert not page.errors and not locked.errors
    page.close()
    locked.close()


def test_automatic_aruco_calibration_recovers_the_known_maps(rig):
    page = open_setup_tab(rig)
    page.select_option('#cal-mode', 'viewport_is_display')
    page.click('#cal-auto')
    try:
        page.wait_for_selector('#cal-result:not([hidden])', timeout=60000)
    except Exception:
        tail = [line for line in rig['lines'] if 'display' in line or 'console' in line][-15:]
        raise AssertionError(f'no calibration result: {text(page, "toast")!r} {page.errors}\n'
                             + '\n'.join(tail)) from None
    page.wait_for_function("document.getElementById('cal-preview').complete", timeout=10000)
    got = {k: float(text(page, f'cal-new-{k}')) for k in 'abcdefgh'}
    assert got['a'] == pytest.approx(CAL.a, rel=5e-3) and got['c'] == pytest.approx(CAL.c, rel=5e-3)
    assert abs(got['b']) < 3e-3 and abs(got['d']) < 3e-3  # 1 camera px = 0.0016 viewport units
    assert (got['e'], got['f'], got['g'], got['h']) == (1366.0, 0.0, 768.0, 0.0)
    report = text(page, 'cal-report')
    assert 'markers' in report
    page.screenshot(path=str(ARTIFACTS / 'setup_calibration.png'), full_page=True)
    before = rig['cal_file'].read_text()
    page.click('#cal-confirm')  # confirm() dialog accepted by the page handler
    page.wait_for_function("document.getElementById('toast').textContent.includes('wrote')", timeout=20000)
    assert 'the tracker re-read it' in text(page, 'toast')
    written = load_calibration(rig['cal_file'])
    assert rig['cal_file'].read_text() != before
    assert written.a == pytest.approx(got['a'], rel=1e-5) and written.notes['tool'] == 'fish_console (ArUco)'
    # the display is back to the fish: the loop goes on
    close_once_the_loop_goes_on(rig, page, 'steps after the calibration')


def test_setup_tuning_clicks_and_background(rig):
    page = open_setup_tab(rig)
    page.wait_for_function("document.getElementById('t-threshold').value === '40'", timeout=20000)
    # tracker tuning against the live mask: the slider reaches the running tracker
    page.evaluate("""() => { const el = document.getElementById('t-threshold');
        el.value = '55'; el.dispatchEvent(new Event('input')); }""")
    deadline = time.monotonic() + 20
    while not any('tracker parameters now: threshold=55.0' in line for line in rig['lines']):
        assert time.monotonic() < deadline, 'the tracker did not get threshold 55'
        time.sleep(0.2)
    page.evaluate("""() => { const el = document.getElementById('t-threshold');
        el.value = '40'; el.dispatchEvent(new Event('input')); }""")
    # the paper's procedure by clicks: boundaries at 10 % / 90 % of the frame, two shown points
    canvas = page.locator('#scam')
    for fx, fy in ((0.1, 0.5), (0.9, 0.5), (0.5, 0.1), (0.5, 0.9), (0.25, 0.25), (0.75, 0.75)):
        box = canvas.bounding_box()
        canvas.click(position={'x': fx * box['width'], 'y': fy * box['height']})
    assert 'p2' in text(page, 's-clicks')
    page.click('#cal-manual')
    page.wait_for_selector('#cal-result:not([hidden])', timeout=20000)
    a, b = float(text(page, 'cal-new-a')), float(text(page, 'cal-new-b'))
    assert a == pytest.approx(1 / 512, rel=0.02) and b == pytest.approx(-0.125, abs=0.01)  # 640 px frame
    assert float(text(page, 'cal-new-e')) == pytest.approx((1100 - 200) / 0.625, rel=0.03)
    page.click('#cal-discard')
    page.wait_for_selector('#cal-result[hidden]', state='attached')
    # a background from the live camera, written only after "write it"
    before = rig['bg_file'].read_bytes()
    page.fill('#b-frames', '5')
    page.fill('#b-every', '2')
    page.click('#b-capture')
    page.wait_for_selector('#b-result:not([hidden])', timeout=60000)
    page.wait_for_function("document.getElementById('b-preview').complete", timeout=10000)
    assert rig['bg_file'].read_bytes() == before  # nothing written yet
    page.screenshot(path=str(ARTIFACTS / 'setup_background.png'), full_page=True)
    page.click('#b-confirm')
    page.wait_for_function("document.getElementById('toast').textContent.includes('wrote')", timeout=20000)
    assert 'the tracker re-read it' in text(page, 'toast')
    import cv2

    img = cv2.imread(str(rig['bg_file']))
    assert img.shape == (540, 640, 3) and rig['bg_file'].read_bytes() != before
    close_once_the_loop_goes_on(rig, page, 'steps after the new background')


def test_classifier_from_clicks_on_a_frozen_frame(rig):
    import urllib.request

    import cv2
    import numpy as np

    page = open_setup_tab(rig)
    # a frame with both kinds of fish in view: real fish are dark, the virtual fish have red heads
    for _ in range(20):
        page.click('#cls-freeze')
        try:
            page.wait_for_function(
                "document.getElementById('s-cam-info').textContent.startsWith('frozen')", timeout=15000
            )
        except Exception:
            raise AssertionError(f'no frozen frame: {text(page, "toast")!r} {page.errors}') from None
        fid = page.evaluate('frozen.id')
        with urllib.request.urlopen(f'{rig["url"]}api/preview/{fid}.jpg', timeout=10) as r:
            img = cv2.imdecode(np.frombuffer(r.read(), np.uint8), cv2.IMREAD_COLOR).astype(int)
        dark = np.argwhere(img.max(axis=2) < 60)
        red = np.argwhere((img[:, :, 2] > 150) & (img[:, :, 1] < 110) & (img[:, :, 0] < 110))
        if len(dark) > 40 and len(red) > 20:
            break
        page.click('#cls-live')
        page.wait_for_timeout(1500)
    else:
        raise AssertionError('no frame with both real and virtual fish in view')
    h, w = img.shape[:2]
    rng = np.random.default_rng(0)

    canvas = page.locator('#scam')

    def click(points, kind):
        page.select_option('#s-click', kind)
        for v, u in points[rng.choice(len(points), 6, replace=False)]:
            box = canvas.bounding_box()
            canvas.click(position={'x': (u + 0.5) / w * box['width'], 'y': (v + 0.5) / h * box['height']})

    click(dark, 'real')
    click(red, 'virtual')
    assert text(page, 'cls-count') == '6 real, 6 virtual'
    page.fill('#cls-radius', '2')
    page.click('#cls-train')
    page.wait_for_selector('#cls-result:not([hidden])', timeout=120000)
    page.wait_for_function("document.getElementById('cls-preview').complete", timeout=10000)
    acc = float(text(page, 'cls-accuracy').split()[2])
    assert acc >= 80.0, text(page, 'cls-report')
    page.screenshot(path=str(ARTIFACTS / 'setup_classifier.png'), full_page=True)
    before = rig['lut_file'].read_bytes()
    page.click('#cls-confirm')
    page.wait_for_function("document.getElementById('toast').textContent.includes('wrote')", timeout=30000)
    assert 'the tracker re-read the LUT' in text(page, 'toast')
    assert rig['lut_file'].read_bytes() != before
    assert (rig['lut_file'].parent / 'classifier_model.npz').is_file()
    from fish_vision.classifier import ColourLut

    lut = ColourLut.load(rig['lut_file'])
    assert lut.is_real_bgr(np.array([[30, 30, 30]], np.uint8))[0]  # a dark fish colour is real
    close_once_the_loop_goes_on(rig, page, 'steps after the new classifier')
