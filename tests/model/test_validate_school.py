"""tools/validate_school in its quick form: the files it writes, a one-fish recording, the errors."""

import json

import numpy as np
import pytest

from fishrig_tools import validate_school as vs


def test_quick_pair(tmp_path):
    assert vs.main(['--out', str(tmp_path), '--quick']) == 0
    result = json.loads((tmp_path / 'validation.json').read_text())
    assert result['n_fish'] == 2 and result['frames'] == 1500
    assert (tmp_path / 'validation.png').stat().st_size > 10_000
    for name in ('speed', 'kick_duration', 'kick_length', 'wall_distance', 'fish_distance',
                 'relative_heading', 'viewing_angle'):
        row = result['statistics'][name]['model']
        assert {'median_data', 'median_model', 'w1', 'ks', 'n_data', 'n_model'} <= set(row)
        assert row['n_data'] > 50 and row['n_model'] > 50
    assert 'centroid_model' in result['statistics']['speed']
    assert 'centroid_model' not in result['statistics']['fish_distance']
    lines = (tmp_path / 'model_trajectories.csv').read_text().splitlines()
    assert lines[0] == 't,fish,x,y' and len(lines) == 1 + 2 * 1500
    assert float(lines[-1].split(',')[0]) >= 1499 / 25.0 - 1e-9


def test_one_fish_recording(tmp_path):
    one = tmp_path / 'one.dat'
    np.savetxt(one, np.loadtxt(vs.DEFAULT_DATA)[:1500, :2])
    assert vs.main(['--out', str(tmp_path / 'out'), '--data', str(one)]) == 0
    result = json.loads((tmp_path / 'out' / 'validation.json').read_text())
    assert result['n_fish'] == 1 and 'fish_distance' not in result['statistics']


def test_errors(tmp_path, capsys):
    assert vs.main(['--out', str(tmp_path), '--data', str(tmp_path / 'missing.dat')]) == 2
    bad = tmp_path / 'bad.dat'
    bad.write_text('1 2 3\n' * 100)
    assert vs.main(['--out', str(tmp_path), '--data', str(bad)]) == 2
    still = tmp_path / 'still.dat'        # fish that hardly move: refused as unusable
    rng = np.random.default_rng(0)
    np.savetxt(still, 500 + rng.normal(0, 3, (2000, 4)))
    assert vs.main(['--out', str(tmp_path), '--data', str(still)]) == 1
    err = capsys.readouterr().err
    assert 'validate_school: ' in err and 'usable' in err


@pytest.mark.parametrize('r', [30.0, 400.0])
def test_fit_arena_recovers_a_circle(r):
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 2 * np.pi, 20000)
    rho = r * np.sqrt(rng.uniform(0, 1, a.size))
    xy = np.c_[100 + rho * np.cos(a), 200 + rho * np.sin(a)]
    centre, radius = vs.fit_arena(xy)
    assert np.allclose(centre, (100, 200), atol=0.02 * r) and abs(radius - r) < 0.03 * r
