"""The golden run (strict lockstep, fixed seed) against the committed golden_steps.csv, on a quiet
machine and again with two busy-loop processes beside it: the same seed gives the same steps and the
same analysis whatever the load. Regenerate after an intended change: see golden.py."""

import json
import subprocess
import sys

import golden
import pytest

pytestmark = [pytest.mark.graph, pytest.mark.timeout(600)]


def _conditions(run_dir):
    res = json.loads((run_dir / 'analysis' / 'results.json').read_text())
    keep = ('n_left', 'n_right', 'mean_left', 'mean_right', 'difference', 'welch_p', 'bhattacharyya')
    return {name: {k: c.get(k) for k in keep} for name, c in res['conditions'].items()}


@pytest.fixture(scope='module')
def quiet_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('golden')
    proc = golden.run_protocol(tmp / 'run', tmp / 'cache')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return tmp


def test_golden_run_gives_the_committed_steps(quiet_run):
    rows = golden.step_rows(quiet_run / 'run')
    diff = golden.first_difference(golden.read_expected(), rows)
    assert diff is None, (f'{diff}\nIf the change is intended, regenerate: scripts/with-env python '
                          'tests/golden/golden.py --update (and review the diff of golden_steps.csv)')
    meta = json.loads((quiet_run / 'run' / 'protocol.json').read_text())
    assert meta['speedup'] == 'max' and all(p['missed_boundaries'] == 0 for p in meta['phases'])


def test_same_seed_same_steps_and_analysis_with_the_cpu_loaded(quiet_run, tmp_path):
    hogs = [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(2)]
    try:
        proc = golden.run_protocol(tmp_path / 'run', quiet_run / 'cache')
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert golden.step_rows(tmp_path / 'run') == golden.step_rows(quiet_run / 'run')
    assert _conditions(tmp_path / 'run') == _conditions(quiet_run / 'run')


def _check_golden(tmp_path, school):
    """A fresh run of ``school``'s golden protocol against its committed file, 0 missed boundaries."""
    proc = golden.run_protocol(tmp_path / 'run', tmp_path / 'cache', ['--no-analysis'], school=school)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    diff = golden.first_difference(golden.read_expected(school), golden.step_rows(tmp_path / 'run'))
    name = golden.SCHOOLS[school][0].name
    assert diff is None, (f'{diff}\nIf the change is intended, regenerate: scripts/with-env python '
                          f'tests/golden/golden.py --update --school {school} (and review the diff of '
                          f'{name})')
    meta = json.loads((tmp_path / 'run' / 'protocol.json').read_text())
    assert all(p['missed_boundaries'] == 0 for p in meta['phases'])


def test_golden_run_of_the_individual_based_school_gives_its_committed_steps(tmp_path):
    # fish_sim school_model ibm, 5 fish: its own golden file (golden_steps_ibm.csv)
    _check_golden(tmp_path, 'ibm')


def test_golden_run_of_the_camera_graph_gives_the_steps_of_the_loop_before_its_overlap(tmp_path):
    # sim-image: fish_sim renders every tick's camera frame and the real tracker measures it; the golden
    # file was written with FISHRIG_SIM_IMAGE_FAST=0 (rendering and the display's drawing one after the
    # other), so the overlapped loop must give the same steps
    _check_golden(tmp_path, 'sim-image')
