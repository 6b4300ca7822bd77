"""Protocol runs started from the console (fish_console.protocol_runs, no ROS): the request checks
(protocol from the list, folder name under the runs root, label), one run at a time, a clean stop
(SIGINT -> exit 130) and the report served read-only; the child is a real process."""

import json
import sys
import time

import pytest

from fish_console.protocol_runs import ProtocolRuns, RunError, check_request, command, other_run

# stands in for tools/protocol --attach: writes the analysis, then waits for SIGINT (exit 130)
CHILD = r'''
import pathlib, signal, sys, time
out = pathlib.Path(sys.argv[sys.argv.index('--out') + 1])
signal.signal(signal.SIGINT, lambda *a: sys.exit(130))
(out / 'analysis').mkdir()
(out / 'analysis' / 'report.md').write_text('# report\n')
time.sleep(60)
'''


@pytest.fixture
def dirs(tmp_path):
    protos = tmp_path / 'protocol'
    protos.mkdir()
    (protos / 'short.yaml').write_text('name: short\n')
    (protos / 'notes.txt').write_text('not a protocol\n')
    return protos, tmp_path / 'runs'


def test_requests_are_checked_and_never_name_a_path(dirs):
    protos, runs = dirs
    p, out, label = check_request({'protocol': 'short.yaml', 'out': 'day1', 'label': 'first'}, protos, runs)
    assert (p, out, label) == (protos / 'short.yaml', runs / 'day1', 'first')
    bad = [{'protocol': 'notes.txt', 'out': 'a'}, {'protocol': '../x.yaml', 'out': 'a'},
           {'protocol': 'short.yaml', 'out': '../up'}, {'protocol': 'short.yaml', 'out': '/abs'},
           {'protocol': 'short.yaml', 'out': 'a/b'}, {'protocol': 'short.yaml', 'out': '.hidden'},
           {'protocol': 'short.yaml', 'out': 'a', 'label': 'two\nlines'}, {'protocol': 'short.yaml'}]
    for data in bad:
        with pytest.raises(RunError):
            check_request(data, protos, runs)
    assert command('tools/protocol', 'rig', p, out, 'tank2')[:2] == ['tools/protocol', '--attach']


def _runs(dirs, tmp_path):
    script = tmp_path / 'child.py'
    script.write_text(CHILD)
    protos, runs = dirs

    def popen(cmd, **kw):
        import subprocess
        return subprocess.Popen([sys.executable, str(script)] + cmd[1:], **kw)
    return ProtocolRuns('tools/protocol', 'rig', protos, runs, popen=popen)


def test_one_run_at_a_time_stopped_cleanly_with_its_report(dirs, tmp_path):
    pr = _runs(dirs, tmp_path)
    st = pr.start({'protocol': 'short.yaml', 'out': 'day1', 'label': 'first day'})
    assert st['active'] and st['run']['state'] == 'running'
    started = json.loads((dirs[1] / 'day1' / 'console_run.json').read_text())
    assert started['label'] == 'first day' and started['protocol'] == 'short.yaml'
    with pytest.raises(RunError) as err:
        pr.start({'protocol': 'short.yaml', 'out': 'day2'})
    assert err.value.status == 409 and 'day1' in str(err.value)
    report = dirs[1] / 'day1' / 'analysis' / 'report.md'
    for _ in range(200):                           # the child is up (its SIGINT handler set)
        if report.exists():
            break
        time.sleep(0.05)
    st = pr.stop()
    assert not st['active'] and st['run']['returncode'] == 130 and st['run']['state'] == 'stopped'
    assert st['run']['report'] == ['report.md']
    assert pr.report_file('day1', 'report.md') == (b'# report\n', 'text/plain; charset=utf-8')
    for name, which in (('day1', 'protocol.json'), ('../day1', 'report.md'), ('day9', 'results.json')):
        with pytest.raises(RunError) as err:
            pr.report_file(name, which)
        assert err.value.status in (400, 404)
    with pytest.raises(RunError) as err:          # the folder exists now
        pr.start({'protocol': 'short.yaml', 'out': 'day1'})
    assert err.value.status == 409


def test_a_run_active_elsewhere_on_the_tank_refuses_a_start(dirs, tmp_path):
    pr = _runs(dirs, tmp_path)
    with pytest.raises(RunError) as err:
        pr.start({'protocol': 'short.yaml', 'out': 'x'}, other_run='train (tools/protocol)')
    assert err.value.status == 409 and not (dirs[1] / 'x').exists()


def test_a_rig_not_set_up_refuses_a_start_and_protocol_status_tells_of_other_runs(dirs, tmp_path):
    pr = _runs(dirs, tmp_path)
    with pytest.raises(RunError) as err:
        pr.start({'protocol': 'short.yaml', 'out': 'x'}, blocked='set the rig up first: background')
    assert err.value.status == 409 and 'background' in str(err.value) and not (dirs[1] / 'x').exists()
    assert other_run({'phase': 'train', 'run_dir': 'runs/p1'}, 1.0) == 'runs/p1, phase train'
    assert other_run({'phase': 'done'}, 1.0) is None
    assert other_run({'phase': 'train'}, 60.0) is None          # stopped reporting long ago
    assert other_run(None, None) is None
