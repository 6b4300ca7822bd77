"""tools/analyze on bags written here with known samples: numbers, files, and every kind of bad input."""

import csv
import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from fishrig_tools import analyze, bagio, synthbag

ROOT = Path(__file__).resolve().parents[2]
CENTRES = np.arange(20) * 0.05 + 0.025          # the 20 default bins' centres


def strict_json(path):
    def bad(value):
        raise AssertionError(f'non-standard JSON constant {value}')
    return json.loads(Path(path).read_text(), parse_constant=bad)


@pytest.fixture(scope='module')
def protocol_run(tmp_path_factory):
    """A protocol folder: learned / stay_at_edge / no_stimulus / train, known x_real per direction."""
    root = tmp_path_factory.mktemp('run')
    rng = np.random.default_rng(11)
    truth = {}
    for name, (ml, mr) in {'learned': (0.358, 0.525), 'stay_at_edge': (0.461, 0.562),
                           'no_stimulus': (0.501, 0.495)}.items():
        d = synthbag.alternating_direction(240, 30, first=-1)
        x = np.clip(np.where(d > 0, mr, ml) + rng.normal(0, 0.12, len(d)), 0, 1)
        synthbag.make_graph_bag(root / name, x, d, mode=name, centroid_hz=2, run_info={'label': name})
        truth[name] = (x, d)
    d = np.repeat([1, -1], 60)
    synthbag.make_graph_bag(root / 'train', rng.uniform(0, 1, 120), d, mode='train')
    out = root / 'analysis'
    res = analyze.analyze_paths([root], out)
    return root, out, res, truth


def test_protocol_folder_means_and_welch_equal_scipy(protocol_run):
    root, out, res, truth = protocol_run
    saved = strict_json(out / 'results.json')
    assert list(saved['conditions']) == ['learned', 'stay_at_edge', 'no_stimulus']
    assert list(saved['training']) == ['train']
    for name, (x, d) in truth.items():
        r = saved['conditions'][name]
        left, right = x[d == -1], x[d == 1]
        assert r['n_left'] == len(left) == 120 and r['n_right'] == len(right) == 120
        assert r['mean_left'] == pytest.approx(left.mean(), rel=1e-12)
        assert r['mean_right'] == pytest.approx(right.mean(), rel=1e-12)
        assert r['difference'] == pytest.approx(right.mean() - left.mean(), rel=1e-12)
        assert r['welch_p'] == pytest.approx(sps.ttest_ind(right, left, equal_var=False).pvalue, rel=1e-9)
        assert r['source'].startswith('/agent/step')
        assert r['autocorrelation_aware']['phase_permutation']['n_phases'] == 8
        assert r['run_info']['label'] == name
        assert sum(r['hist_left']) == 120 and len(r['hist_left']) == 20
    assert saved['conditions']['learned']['welch_p'] < 1e-10
    assert saved['conditions']['no_stimulus']['paper']['welch_p'] == 0.58


def test_protocol_folder_outputs(protocol_run):
    root, out, res, truth = protocol_run
    for stem in ('timeseries', 'bhattacharyya', 'hist_learned', 'hist_stay_at_edge', 'hist_no_stimulus',
                 'learning_curve_train'):
        for ext in ('png', 'svg'):
            assert (out / f'{stem}.{ext}').stat().st_size > 1000, stem
    report = (out / 'report.md').read_text()
    assert '(paper Table 4)' in report and 'Autocorrelation-aware' in report and 'learning curve' in report
    assert '/agent/step (fish_msgs/msg/AgentStep' in report and '![time series](timeseries.png)' in report
    rows = list(csv.DictReader(open(out / 'samples.csv')))
    assert len(rows) == 3 * 240 + 120
    assert list(rows[0])[:9] == ['condition', 'step', 't', 'direction', 'x_real', 'y_real', 'x_virtual',
                                 'reward', 'mode']
    first = next(r for r in rows if r['condition'] == 'learned')
    assert float(first['x_real']) == pytest.approx(truth['learned'][0][0])
    assert res['training']['train']['n_steps'] == 120


def test_bhattacharyya_equals_closed_form_on_constructed_histograms(tmp_path):
    # left: 30 samples in bin 2, 10 in bin 3; right: 20 in bin 3, 20 in bin 4
    # p = (3/4, 1/4, 0), q = (0, 1/2, 1/2) -> BC = sqrt(1/8) -> D_B = ln(sqrt(8))
    x = np.concatenate([[CENTRES[2]] * 30, [CENTRES[3]] * 10, [CENTRES[3]] * 20, [CENTRES[4]] * 20])
    d = np.array([-1] * 40 + [1] * 40)
    synthbag.make_graph_bag(tmp_path / 'constructed', x, d)
    # disjoint: left all in bin 1, right all in bin 18 -> inf
    synthbag.make_graph_bag(tmp_path / 'disjoint', [CENTRES[1]] * 10 + [CENTRES[18]] * 10,
                            [-1] * 10 + [1] * 10)
    assert analyze.main([str(tmp_path / 'constructed'), str(tmp_path / 'disjoint'), '--out',
                         str(tmp_path / 'out')]) == 0
    saved = strict_json(tmp_path / 'out' / 'results.json')
    c = saved['conditions']['constructed']
    assert c['bhattacharyya'] == pytest.approx(math.log(math.sqrt(8)))
    assert c['hist_left'][2:5] == [30, 10, 0] and c['hist_right'][2:5] == [0, 20, 20]
    assert c['mean_bin_left'] == 2 and c['mean_bin_right'] == 4   # right mean 0.2 = lower edge of bin 4
    assert saved['conditions']['disjoint']['bhattacharyya'] == 'inf'
    assert 'inf' in saved['json_encoding']


def test_bins_option_applies_to_every_condition(tmp_path):
    synthbag.make_graph_bag(tmp_path / 'a', [0.1, 0.9] * 10, [-1, 1] * 10)
    synthbag.make_graph_bag(tmp_path / 'b', [0.2, 0.7] * 10, [-1, 1] * 10)
    res = analyze.analyze_paths([tmp_path / 'a', tmp_path / 'b'], tmp_path / 'out', bins=7, formats=('png',))
    assert res['bins']['count'] == 7
    assert all(len(r['hist_left']) == 7 for r in res['conditions'].values())


def run_cli(*args):
    proc = subprocess.run([str(ROOT / 'tools' / 'analyze'), *map(str, args)], capture_output=True, text=True,
                          timeout=120)
    assert 'Traceback' not in proc.stderr + proc.stdout
    return proc


def test_non_bag_path_is_a_clear_error(tmp_path):
    (tmp_path / 'notes').mkdir()
    (tmp_path / 'notes' / 'readme.txt').write_text('hello')
    proc = run_cli(tmp_path / 'notes', '--out', tmp_path / 'out')
    assert proc.returncode == 2
    assert proc.stderr.strip().count('\n') == 0 and 'not a rosbag2 bag' in proc.stderr
    assert not (tmp_path / 'out').exists()
    proc = run_cli(tmp_path / 'readme.md', '--out', tmp_path / 'out')
    assert proc.returncode == 2 and 'no such file' in proc.stderr


def test_truncated_bag_is_reported_not_fatal(tmp_path):
    d = synthbag.alternating_direction(400, 50)
    x = np.where(d > 0, 0.6, 0.4)
    bag = tmp_path / 'cut'
    writer = bagio.BagWriter(bag, flush_period=-1)
    msgs = list(synthbag.graph_messages(x, d, centroid_hz=10))
    for i, (topic, msgtype, stamp, msg) in enumerate(msgs):
        writer.add_topic(topic, msgtype)
        writer.write_message(topic, stamp, msg, msgtype)
        if i == len(msgs) // 2:
            writer.flush()
            keep = writer.writer.storage.bio.tell()
    writer.writer.storage.bio.flush()
    data = (bag / 'cut.mcap').read_bytes()
    writer.writer.storage.bio.close()
    (bag / 'cut.mcap').write_bytes(data[:keep + 100])        # a hard kill: cut, no metadata.yaml
    proc = run_cli(bag, '--out', tmp_path / 'out', '--no-svg')
    assert proc.returncode == 0, proc.stderr
    assert 'bag truncated: read' in proc.stderr
    saved = strict_json(tmp_path / 'out' / 'results.json')
    c = saved['conditions']['cut']
    assert c['truncated'] and c['truncation'].startswith('bag truncated: read ')
    assert 100 < c['n_steps'] < 400
    assert 'bag truncated' in (tmp_path / 'out' / 'report.md').read_text()


def test_missing_topics_report_what_is_missing(tmp_path, capsys):
    store = bagio.project_typestore()
    Int8 = store.types['std_msgs/msg/Int8']
    bagio.write_synthetic_bag(tmp_path / 'actions', [('/agent/action', 'std_msgs/msg/Int8', i, Int8(data=1))
                                                     for i in range(1, 5)])
    assert analyze.main([str(tmp_path / 'actions'), '--out', str(tmp_path / 'out')]) == 1
    err = capsys.readouterr().err
    assert 'no /agent/step topic' in err and '/school/centroid' in err
    report = (tmp_path / 'out' / 'report.md').read_text()
    assert '## What is missing' in report and 'topics present: /agent/action' in report
    assert strict_json(tmp_path / 'out' / 'results.json')['conditions']['actions']['n_steps'] == 0


def test_empty_bag(tmp_path, capsys):
    bagio.write_synthetic_bag(tmp_path / 'empty', [])
    assert analyze.main([str(tmp_path / 'empty'), '--out', str(tmp_path / 'out')]) == 1
    assert 'empty bag' in capsys.readouterr().err
    assert 'empty bag' in (tmp_path / 'out' / 'report.md').read_text()


def test_one_direction_only(tmp_path, capsys):
    synthbag.make_graph_bag(tmp_path / 'right_only', np.linspace(0.4, 0.8, 50), [1] * 50)
    assert analyze.main([str(tmp_path / 'right_only'), '--out', str(tmp_path / 'out')]) == 1
    assert 'only one target direction' in capsys.readouterr().err
    saved = strict_json(tmp_path / 'out' / 'results.json')
    r = saved['conditions']['right_only']
    assert r['n_left'] == 0 and r['n_right'] == 50 and r['mean_left'] is None and r['welch_p'] is None
    assert r['mean_right'] == pytest.approx(0.6)
    assert (tmp_path / 'out' / 'hist_right_only.png').exists()


def test_centroid_only_bag_resampled_and_direction(tmp_path, capsys):
    store = bagio.project_typestore()
    P, H, T, Pt = (store.types[t] for t in ('geometry_msgs/msg/PointStamped', 'std_msgs/msg/Header',
                                             'builtin_interfaces/msg/Time', 'geometry_msgs/msg/Point'))
    t0 = 1_700_000_000 * 10**9
    msgs = []
    for k in range(600):                      # 60 s at 10 Hz; x = 0.3 for 30 s, then 0.7
        ns = t0 + k * 10**8
        msgs.append(('/school/centroid', 'geometry_msgs/msg/PointStamped', ns,
                     P(header=H(stamp=T(sec=ns // 10**9, nanosec=ns % 10**9), frame_id='v'),
                       point=Pt(x=0.3 if k < 300 else 0.7, y=0.5, z=0.0))))
    bagio.write_synthetic_bag(tmp_path / 'centroid', msgs)
    assert analyze.main([str(tmp_path / 'centroid'), '--out', str(tmp_path / 'a')]) == 1
    assert 'target direction unknown' in capsys.readouterr().err
    assert 'resampled to 1 s steps' in (tmp_path / 'a' / 'report.md').read_text()
    assert analyze.main([str(tmp_path / 'centroid'), '--out', str(tmp_path / 'b'),
                         '--direction', 'switch:30:left']) == 0
    r = strict_json(tmp_path / 'b' / 'results.json')['conditions']['centroid']
    assert r['n_steps'] == 60 and r['n_left'] == 30 and r['n_right'] == 30
    assert r['mean_left'] == pytest.approx(0.3) and r['mean_right'] == pytest.approx(0.7)
    assert 'resampled' in r['source']


def test_condition_names_and_bad_options(tmp_path, capsys):
    synthbag.make_graph_bag(tmp_path / 'x', [0.2, 0.8] * 5, [-1, 1] * 5)
    assert analyze.main(['--condition', f'learned={tmp_path / "x"}', '--out', str(tmp_path / 'o')]) == 0
    assert 'learned' in strict_json(tmp_path / 'o' / 'results.json')['conditions']
    assert analyze.main(['--condition', 'oops', '--out', str(tmp_path / 'o2')]) == 2
    assert analyze.main([str(tmp_path / 'x'), '--direction', 'up', '--out', str(tmp_path / 'o3')]) == 2
    assert analyze.main([]) == 2
    err = capsys.readouterr().err
    assert 'bad --condition' in err and 'bad --direction' in err and 'no input' in err
