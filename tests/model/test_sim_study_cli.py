"""tools/sim_study end to end on a reduced grid, reproducibility across --jobs, bad input."""

import json
import subprocess
from pathlib import Path

import pytest

from fish_core import AgentParams, load_q
from fishrig_tools import sim_study

ROOT = Path(__file__).resolve().parents[2]
SMALL = ['--quick', '--N-max', '1e3', '--trials', '2', '--heuristic-trials', '2', '--M', '500',
         '--p', '0,0.9', '--no-progress']


def test_quick_writes_every_output(tmp_path, capsys):
    out = tmp_path / 'study'
    assert sim_study.main(SMALL + ['--out', str(out), '--variants', 'paper,heading', '--seed', '4',
                                   '--jobs', '1']) == 0
    for name in ('results.csv', 'results.json', 'fig_reward_vs_N.png', 'fig_reward_vs_N.svg',
                 'fig_ratio_vs_N.png', 'fig_ratio_vs_N.svg', 'report.md'):
        assert (out / name).stat().st_size > 0, name
    doc = json.loads((out / 'results.json').read_text())
    assert doc['seed'] == 4 and doc['git_revision'] and 'numba' in doc['software']
    assert {'p', 'N', 'trials', 'R_mean', 'R_std', 'R_hat', 'ratio', 'R_trials'} <= set(doc['rows'][0])
    assert [(r['p'], r['N']) for r in doc['rows']] == [(0.0, 100), (0.0, 1000), (0.9, 100), (0.9, 1000)]
    assert set(doc['rows_by_variant']) == {'paper', 'heading'}
    for r in doc['rows']:
        assert r['trials'] == 2 and len(r['R_trials']) == 2
        assert r['ratio'] == pytest.approx(r['R_mean'] / r['R_hat'])
    lines = (out / 'results.csv').read_text().strip().splitlines()
    assert len(lines) == 1 + 2 * 4 * 2 + 2 * 2          # header + learned (2 variants) + heuristic
    q, meta = load_q(out / 'q_tables' / 'q_p0.9_N1000.npz', expected_shape=AgentParams().q_shape)
    assert meta['N'] == 1000 and meta['p'] == 0.9 and meta['seed'] == 4
    load_q(out / 'q_tables' / 'q_heading_p0_N100.npz',
           expected_shape=AgentParams(state_variant='heading').q_shape)
    report = (out / 'report.md').read_text()
    assert 'Ratio R / R_hat' in report and 'side by side' in report
    assert 'ratio R/R_hat' in capsys.readouterr().out


def test_same_seed_same_numbers_whatever_jobs(tmp_path):
    docs = []
    for jobs in (1, 2):
        out = tmp_path / f'j{jobs}'
        assert sim_study.main(SMALL + ['--out', str(out), '--jobs', str(jobs), '--no-q-tables']) == 0
        docs.append(json.loads((out / 'results.json').read_text()))
    assert docs[0]['rows'] == docs[1]['rows']


@pytest.mark.parametrize('args, message', [
    (['--p', '1.5'], 'p_ignore'),
    (['--jobs', '0'], '--jobs'),
    (['--variants', 'velocity'], 'velocity'),
    (['--N-max', '10', '--N-min', '100'], 'N-min'),
    (['--trials', 'many'], 'trials'),
])
def test_bad_input_one_line_nonzero(args, message, tmp_path):
    proc = subprocess.run([str(ROOT / 'tools' / 'sim_study'), '--out', str(tmp_path / 'x'),
                           '--no-progress'] + args,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and message in err[0] and 'Traceback' not in proc.stderr
    assert not (tmp_path / 'x').exists()


def test_lanes_stream_runs_the_grid_and_says_so(tmp_path):
    """--stream lanes: every trial (learned and heuristic) on the lanes kernel, grouped; results.json
    records the stream; the same numbers whatever --jobs; an IBM school is refused."""
    docs = []
    for jobs in (1, 2):
        out = tmp_path / f'lanes{jobs}'
        assert sim_study.main(SMALL + ['--out', str(out), '--jobs', str(jobs), '--stream', 'lanes',
                                       '--variants', 'paper,heading']) == 0
        docs.append(json.loads((out / 'results.json').read_text()))
    assert docs[0]['params']['stream'] == 'lanes' and docs[0]['rows'] == docs[1]['rows']
    lines = (tmp_path / 'lanes1' / 'results.csv').read_text().strip().splitlines()
    assert len(lines) == 1 + 2 * 4 * 2 + 2 * 2
    for r in docs[0]['rows']:
        assert r['trials'] == 2 and -1.0 <= r['R_mean'] <= 1.0 and r['R_hat'] > 0.2
    load_q(tmp_path / 'lanes1' / 'q_tables' / 'q_p0.9_N1000.npz', expected_shape=AgentParams().q_shape)
    proc = subprocess.run([str(ROOT / 'tools' / 'sim_study'), '--out', str(tmp_path / 'x'),
                           '--stream', 'lanes', '--school', 'ibm'] + SMALL, capture_output=True, text=True)
    assert proc.returncode == 2 and '--stream lanes' in proc.stderr
