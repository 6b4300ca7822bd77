"""The first day at the rig (issue 22) as a new user meets it in a real Chromium, for the two journey
tests (tests/console/test_first_day_browser.py: sim-image; tests/vision/test_first_day_rig.py: the rig
on Aravis's fake camera): `tools/graph CONFIG --console` with no set-up files yet (a temporary folder
named by --set), the Run tab's checklist says what is missing, the Set-up tab makes the background,
the classifier (clicks on a frozen frame) and the calibration, the tracker starts tracking without a
restart, and a short protocol started from the page runs on that graph to its end and links its
report. Screenshots: runs/test-artifacts/first-day/<config>/."""

import contextlib
import json
import os
import re
import signal
import subprocess
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np

from helpers.browser import context, playwright
from helpers.ports import free_port

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / 'runs' / 'test-artifacts' / 'first-day'
TOKEN = 'first-day-token-0123456789abcdef'
CLICK_RADIUS = 2           # pixels around each click the classifier trains on (the page's #cls-radius)

# a short protocol: every mode once, a few steps each (the paper's is config/protocol/paper.yaml)
QUICK = ('phases:\n  - {name: train, mode: train, steps: 12}\n'
         '  - {name: learned, mode: learned, steps: 8, rest: 2}\n'
         '  - {name: no_stimulus, mode: no_stimulus, steps: 8, rest: 2}\n')


def first_day_graph(processes, config, tmp_path, extra=(), env=None):
    """tools/graph CONFIG --console on an empty set-up folder; -> (process, base URL, folders)."""
    setup = tmp_path / 'setup'                # nothing in it yet: the rig is not set up
    setup.mkdir()
    protocols = tmp_path / 'protocol'
    protocols.mkdir()
    (protocols / 'first-day.yaml').write_text(
        f'name: first-day\ndescription: the first day, short\nswitch_every: 4\n{QUICK}')
    port = free_port()
    files = {'background_file': setup / 'background.png', 'lut_file': setup / 'classifier_lut.npz',
             'calibration_file': setup / 'calibration.yaml'}
    sets = [f'fish_console.port={port}', f'fish_console.runs_dir={tmp_path / "runs"}',
            f'fish_console.protocol_dir={protocols}', f'fish_console.record_dir={tmp_path / "rec"}',
            'fish_tracker.wait_for_files=true', 'fish_tracker.diagnostics_period=2.0']
    for key, path in files.items():            # the tracker reads them, the console writes them
        sets += [f'fish_tracker.{key}={path}', f'fish_console.{key}={path}']
    cmd = [str(ROOT / 'tools' / 'graph'), config, '--console', *extra]
    for s in sets:
        cmd += ['--set', s]
    graph = processes.start(cmd, env={'FISHRIG_CONSOLE_TOKEN': TOKEN, **(env or {})},
                            name=f'tools/graph {config}')
    graph.wait_for_output('console: open', timeout=120)
    return graph, f'http://127.0.0.1:{port}/', {'setup': setup, 'runs': tmp_path / 'runs', **files}


def text(page, id_):
    return page.inner_text('#' + id_).strip()


def item(page, key):
    return page.locator(f'#ck-items li[data-key="{key}"]')


def wait_item(page, key, ok, timeout=60000):
    page.wait_for_selector(f'#ck-items li[data-key="{key}"].{"ok" if ok else "missing"}', timeout=timeout)


T0 = [time.monotonic()]


def shot(page, shots, name):
    page.evaluate('window.scrollTo(0, 0)')      # the sticky header at the top of the picture
    page.screenshot(path=str(shots / f'{name}.png'), full_page=True)
    print(f'first day: {name} at {time.monotonic() - T0[0]:.0f} s', flush=True)


def open_console(ctx, url):
    page = ctx.new_page()
    page.errors = []
    page.on('pageerror', lambda e: page.errors.append(str(e)))
    page.on('dialog', lambda d: d.accept())
    page.goto(url + f'#token={TOKEN}')
    page.wait_for_function("document.getElementById('conn').textContent === 'live'", timeout=30000)
    page.wait_for_selector('#access.ok', timeout=15000)
    return page


def write_result(page, prefix, shots, name, reread, timeout_s):
    """A computed background / classifier / calibration (#PREFIX-result) looked at, then written: the
    toast says the tracker re-read it."""
    # the result, or the page's refusal (a 'bad' toast): a refusal fails at once with its words
    page.wait_for_function(
        f"!document.getElementById('{prefix}-result').hidden || "
        "document.getElementById('toast').className.includes('bad')", timeout=timeout_s * 1000)
    if page.locator(f'#{prefix}-result').is_hidden():
        shot(page, shots, name + '-refused')
        raise AssertionError(f'the page refused it: {text(page, "toast")}')
    page.wait_for_function(f"document.getElementById('{prefix}-preview').complete", timeout=10000)
    shot(page, shots, name)
    page.click(f'#{prefix}-confirm')
    page.wait_for_function("document.getElementById('toast').textContent.includes('wrote')", timeout=60000)
    assert reread in text(page, 'toast'), text(page, 'toast')


def checklist_says_what_is_missing(page, shots):
    wait_item(page, 'camera', True)
    for key, tool in (('background', 'tools/background'), ('classifier', 'tools/train_classifier'),
                      ('calibration', 'tools/calibrate')):
        wait_item(page, key, False)
        # missing until the tracker answers too ("has not answered yet"): then it names the tool
        try:
            page.wait_for_function(
                f"document.querySelector('#ck-items li[data-key=\"{key}\"]').textContent.includes('{tool}')",
                timeout=60000)
        except Exception:
            raise AssertionError(item(page, key).inner_text()) from None
    assert page.locator('#c-apply').is_disabled() and page.locator('#p-start').is_disabled()
    assert 'set the rig up first' in page.locator('#c-apply').get_attribute('title')
    assert 'set the rig up first' in text(page, 'c-blocked')
    shot(page, shots, '01-run-tab-not-set-up')


def capture_background(page, files, shots):
    item(page, 'background').locator('a[data-panel]').click()      # the checklist's link
    page.wait_for_selector('#tab-setup:not([hidden])')
    page.fill('#b-frames', '5')
    page.fill('#b-every', '2')
    page.click('#b-capture')
    write_result(page, 'b', shots, '02-background', 'the tracker re-read it', 90)
    assert cv2.imread(str(files['background_file'])) is not None


def _on_foreground(points, img, background):
    """The points whose whole click disc is foreground (the console trains on foreground pixels only:
    tracker threshold 40, here 60 for the preview's JPEG error), as a person clicks fish, not the tank."""
    d = img - background.astype(int)
    fg = (np.einsum('ijk,ijk->ij', d, d) > 60 ** 2).astype(np.uint8)
    inside = cv2.erode(fg, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * CLICK_RADIUS + 3,) * 2)) > 0
    return points[inside[points[:, 0], points[:, 1]]]


def _frozen_frame(page, url, want, background):
    """Freeze camera frames until ``want(img)`` gives (real, virtual) pixel lists of foreground pixels,
    both long enough."""
    for _ in range(20):
        page.click('#cls-freeze')
        page.wait_for_function(
            "document.getElementById('s-cam-info').textContent.startsWith('frozen')", timeout=15000)
        fid = page.evaluate('frozen.id')
        with urllib.request.urlopen(f'{url}api/preview/{fid}.jpg', timeout=10) as r:
            img = cv2.imdecode(np.frombuffer(r.read(), np.uint8), cv2.IMREAD_COLOR).astype(int)
        real, virtual = (_on_foreground(p, img, background) for p in want(img))
        if len(real) > 40 and len(virtual) > 20:
            return img, real, virtual
        page.click('#cls-live')
        page.wait_for_timeout(1500)
    raise AssertionError('no frozen frame with both kinds of pixels to click')


def train_classifier(page, url, files, shots, want):
    page.locator('#setup-cls').scroll_into_view_if_needed()
    background = cv2.imread(str(files['background_file']))     # written by the step before
    img, real, virtual = _frozen_frame(page, url, want, background)
    h, w = img.shape[:2]
    rng = np.random.default_rng(0)
    canvas = page.locator('#scam')
    for points, kind in ((real, 'real'), (virtual, 'virtual')):
        page.select_option('#s-click', kind)
        for v, u in points[rng.choice(len(points), 6, replace=False)]:
            box = canvas.bounding_box()
            canvas.click(position={'x': (u + 0.5) / w * box['width'], 'y': (v + 0.5) / h * box['height']})
    assert text(page, 'cls-count') == '6 real, 6 virtual'
    page.fill('#cls-radius', str(CLICK_RADIUS))
    page.click('#cls-train')
    write_result(page, 'cls', shots, '03-classifier', 'the tracker re-read the LUT', 180)
    assert files['lut_file'].is_file()


def calibrate_by_markers(page, files, shots):
    page.locator('#setup-cal').scroll_into_view_if_needed()
    page.select_option('#cal-mode', 'viewport_is_display')
    page.click('#cal-auto')
    write_result(page, 'cal', shots, '04-calibration', 'the tracker re-read it', 90)
    assert files['calibration_file'].is_file()


def calibrate_by_clicks(page, files, shots):
    page.locator('#setup-cal').scroll_into_view_if_needed()
    page.click('#cls-live')
    page.select_option('#s-click', 'left')
    canvas = page.locator('#scam')     # the viewport's boundaries, then the two shown points
    for fx, fy in ((0.1, 0.5), (0.9, 0.5), (0.5, 0.1), (0.5, 0.9), (0.25, 0.25), (0.75, 0.75)):
        box = canvas.bounding_box()
        canvas.click(position={'x': fx * box['width'], 'y': fy * box['height']})
    assert 'p2' in text(page, 's-clicks')
    page.click('#cal-manual')
    write_result(page, 'cal', shots, '04-calibration', 'the tracker re-read it', 30)
    assert files['calibration_file'].is_file()


def rig_is_set_up(page, graph, shots, tracking):
    page.click("header nav button[data-tab='run']")
    page.wait_for_function(
        "document.getElementById('ck-summary').textContent === 'the rig is set up'", timeout=60000)
    if tracking:
        wait_item(page, 'tracking', True, 60000)
    graph.wait_for_output('tracker ready', timeout=30)
    assert not re.search(r'fish_tracker (died|restarted)', graph.output), graph.output[-3000:]
    assert page.locator('#c-apply').is_enabled() and page.locator('#p-start').is_enabled()
    shot(page, shots, '05-run-tab-set-up')


def run_protocol(page, url, folders, shots, timeout_s):
    page.select_option('#p-file', 'first-day.yaml')
    page.fill('#p-out', 'day1')
    page.fill('#p-label', 'first day, short protocol')
    page.click('#p-start')
    page.wait_for_function("document.getElementById('p-run').textContent.includes('running')", timeout=20000)
    page.wait_for_selector('#p-box:not([hidden])', timeout=120000)      # protocol/status: phase, step
    shot(page, shots, '06-protocol-running')
    assert page.locator('#p-start').is_disabled()                        # one run per tank
    try:
        page.wait_for_function("document.getElementById('p-run').textContent.includes('day1: done')",
                               timeout=timeout_s * 1000)
    except Exception:
        log = folders['runs'] / 'day1' / 'protocol.log'
        raise AssertionError(f'{text(page, "p-run")!r}\n{log.read_text()[-4000:] if log.exists() else ""}') \
            from None
    page.wait_for_selector('#p-report:not([hidden])', timeout=20000)
    shot(page, shots, '07-protocol-done')
    href = page.get_attribute('#p-report', 'href')
    with urllib.request.urlopen(url.rstrip('/') + href, timeout=10) as r:
        assert r.read().decode().startswith('#')
    meta = json.loads((folders['runs'] / 'day1' / 'protocol.json').read_text())
    assert meta['attached'] and meta['overrides'] == {}              # the graph's own, none set
    assert [ph['phase'] for ph in meta['phases'] if ph.get('bag')] == ['train', 'learned', 'no_stimulus']
    assert (folders['runs'] / 'day1' / 'analysis' / 'results.json').is_file()


def journey(ctx, graph, url, folders, shots, want, calibrate, tracking, protocol_timeout):
    shots.mkdir(parents=True, exist_ok=True)
    page = open_console(ctx, url)
    checklist_says_what_is_missing(page, shots)
    capture_background(page, folders, shots)
    train_classifier(page, url, folders, shots, want)
    calibrate(page, folders, shots)
    rig_is_set_up(page, graph, shots, tracking)
    run_protocol(page, url, folders, shots, protocol_timeout)
    assert not page.errors, page.errors
    page.close()


def dark_and_red(img):
    """sim-image: the real fish are dark, the virtual fish have red heads."""
    return (np.argwhere(img.max(axis=2) < 60),
            np.argwhere((img[:, :, 2] > 150) & (img[:, :, 1] < 110) & (img[:, :, 0] < 110)))


def dark_and_bright(img):
    """The fake camera's test pattern: its darkest pixels labelled real, its brightest virtual; only
    pixels whose whole click disc (CLICK_RADIUS) lies in their class, as a person clicks a fish's middle,
    not its edge. The pattern's ramp wraps from 255 to 0, so a disc at the wrap held both classes' colours:
    many support vectors and an exact LUT whose compile took minutes on some frames."""
    grey = img.mean(axis=2)
    lo, hi = np.percentile(grey, 5), np.percentile(grey, 95)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * CLICK_RADIUS + 3,) * 2)
    inside = [cv2.erode((mask).astype(np.uint8), disc) > 0 for mask in (grey <= lo, grey >= hi)]
    return np.argwhere(inside[0]), np.argwhere(inside[1])




@contextlib.contextmanager
def xvfb():
    """An X server for the display's window (Debian xvfb)."""
    from helpers.sysdeps import ensure
    ensure('xvfb')
    number = 90 + os.getpid() % 100
    proc = subprocess.Popen(['Xvfb', f':{number}', '-screen', '0', '1366x768x24', '-nolisten', 'tcp'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 15
        while not os.path.exists(f'/tmp/.X11-unix/X{number}'):
            assert proc.poll() is None and time.monotonic() < deadline, 'Xvfb did not start'
            time.sleep(0.1)
        yield f':{number}'
    finally:
        proc.terminate()
        proc.wait(10)


def run_first_day(processes, config, tmp_path, want, calibrate, tracking, extra=(), env=None,
                  protocol_timeout=240):
    """The whole journey on CONFIG, then the graph stopped with Ctrl-C (exit 0)."""
    T0[0] = time.monotonic()
    graph, url, folders = first_day_graph(processes, config, tmp_path, extra, env)
    with playwright() as pw, context(pw) as ctx:
        journey(ctx, graph, url, folders, ARTIFACTS / config, want, calibrate, tracking, protocol_timeout)
    graph.send_signal(signal.SIGINT)
    assert graph.proc.wait(60) == 0, graph.output[-3000:]
    return graph
