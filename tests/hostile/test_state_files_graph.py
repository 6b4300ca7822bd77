"""Graph tests: every node given a corrupt or truncated state file at start (Q table, agent
checkpoint, calibration, background, LUT) ends at once with one line `bad parameter NAME: ...` naming
the file, exit code 2, no traceback, and leaves the file exactly as it was (never rewritten)."""

import io
import json

import numpy as np
import pytest

pytestmark = [pytest.mark.graph, pytest.mark.timeout(120)]


def truncated(data, keep=0.5):
    return data[: int(len(data) * keep)]


@pytest.fixture(scope='module')
def good_files(tmp_path_factory):
    """Valid files of every kind, written by the project's own writers."""
    from fish_core.calibration import Calibration, save_calibration
    from fish_core.learner import save_q
    from fish_core.params import AgentParams
    from fish_vision.background import save_background
    from fish_vision.classifier import ColourLut

    d = tmp_path_factory.mktemp('good')
    save_background(d / 'background.png', np.full((54, 64, 3), 200, np.uint8))
    ColourLut.all_real().save(d / 'lut.npz')
    save_calibration(d / 'calibration.yaml', Calibration.for_sizes((64, 54), (1366, 768)))
    save_q(d / 'q.npz', np.zeros(AgentParams().q_shape), {'note': 'test'})
    return {p.name: p.read_bytes() for p in d.iterdir()}


def bad_q_meta():
    buf = io.BytesIO()
    meta = {'source': 'q_agent', 'train_steps': 1800, 'train_steps_done': 'many'}
    np.savez(buf, q=np.zeros((10, 10, 5)), meta=np.array(json.dumps(meta)))
    return buf.getvalue()


def bad_q_shape():
    buf = io.BytesIO()
    np.savez(buf, q=np.zeros((10, 10, 3)))
    return buf.getvalue()


CASES = {
    # id: (package, executable, parameter, file name, corrupt bytes (from the good files), other parameters)
    'tracker-background-truncated': (
        'fish_tracker',
        'tracker_node',
        'background_file',
        'background.png',
        lambda g: truncated(g['background.png']),
        {},
    ),
    'tracker-background-garbage': (
        'fish_tracker',
        'tracker_node',
        'background_file',
        'background.png',
        lambda g: b'\x89PNG\r\n\x1a\n' + b'\x00' * 40,
        {},
    ),
    'tracker-lut-truncated': (
        'fish_tracker',
        'tracker_node',
        'lut_file',
        'lut.npz',
        lambda g: truncated(g['lut.npz']),
        {'background_file': 'background.png'},
    ),
    'tracker-lut-pickle': (
        'fish_tracker',
        'tracker_node',
        'lut_file',
        'lut.npz',
        lambda g: g['q.npz'].replace(b"'<f8'", b"'|O' "),
        {'background_file': 'background.png'},
    ),
    'tracker-calibration-bad-size': (
        'fish_tracker',
        'tracker_node',
        'calibration_file',
        'calibration.yaml',
        lambda g: g['calibration.yaml'].replace(b'- 64\n', b'- sixty-four\n'),
        {'background_file': 'background.png'},
    ),
    'tracker-calibration-binary': (
        'fish_tracker',
        'tracker_node',
        'calibration_file',
        'calibration.yaml',
        lambda g: b'\xff\xfe\x00\x01' * 10,
        {'background_file': 'background.png'},
    ),
    'display-calibration-truncated': (
        'virtual_fish_display',
        'display_node',
        'calibration',
        'calibration.yaml',
        lambda g: truncated(g['calibration.yaml'], 0.3),
        {'output': 'headless'},
    ),
    'sim-calibration-bool': (
        'fish_sim',
        'sim_node',
        'calibration',
        'calibration.yaml',
        lambda g: g['calibration.yaml'].replace(b'a: ', b'a: true #'),
        {'output': 'image'},
    ),
    'agent-q-table-truncated': (
        'q_agent',
        'agent_node',
        'q_table',
        'q.npz',
        lambda g: truncated(g['q.npz']),
        {},
    ),
    'agent-q-table-wrong-shape': ('q_agent', 'agent_node', 'q_table', 'q.npz', lambda g: bad_q_shape(), {}),
    'agent-q-table-bad-metadata': ('q_agent', 'agent_node', 'q_table', 'q.npz', lambda g: bad_q_meta(), {}),
    'agent-checkpoint-corrupt': (
        'q_agent',
        'agent_node',
        'checkpoint',
        'ck.npz',
        lambda g: truncated(g['q.npz'], 0.7),
        {'mode': 'train'},
    ),
    'agent-checkpoint-not-npz': (
        'q_agent',
        'agent_node',
        'checkpoint',
        'ck.npz',
        lambda g: b'Q' * 100,
        {'mode': 'train', 'q_table': 'q.npz'},
    ),
}


@pytest.mark.parametrize('case', sorted(CASES))
def test_corrupt_state_file_at_start_is_one_error_naming_it_exit_2_and_left_untouched(
    processes, tmp_path, good_files, case
):
    package, executable, param, name, corrupt, others = CASES[case]
    for fname, data in good_files.items():
        (tmp_path / fname).write_bytes(data)
    bad = tmp_path / name
    content = corrupt(good_files)
    assert content != good_files.get(name)
    bad.write_bytes(content)
    params = {
        k: (str(tmp_path / v) if isinstance(v, str) and (tmp_path / v).exists() else v)
        for k, v in others.items()
    }
    params[param] = str(bad)
    proc = processes.ros2_run(package, executable, params=params)
    code = proc.proc.wait(60)
    proc.stop()
    out = proc.output
    assert code == 2, f'exit code {code}:\n{out}'
    lines = [line for line in out.splitlines() if f'bad parameter {param}' in line]
    assert len(lines) == 1 and str(bad) in lines[0], out
    assert 'Traceback' not in out, out
    assert bad.read_bytes() == content, 'the node rewrote the file it refused'
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(set(good_files) | {name})  # no temp left
