"""Property-based tests (hypothesis) of every file the project reads: calibration YAML, Q tables and
agent checkpoints (.npz), the tracker's colour LUT (.npz) and background (PNG), graph configurations
and protocol files. Arbitrary, truncated or corrupted bytes give the module's own error naming the
file (CalibrationError, QTableError, ModelError, FrameError, GraphError, ProtocolFileError), never
another exception; valid files round-trip; and nothing is allocated beyond what the file holds."""

import io
import json
import math
import struct
import tracemalloc
import zipfile
import zlib

import numpy as np
import pytest
import yaml
from hypothesis import example, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from fish_core.calibration import Calibration, CalibrationError, load_calibration, save_calibration
from fish_core.learner import QTableError, load_q, save_q
from fish_core.npzfile import NpzError, read_npz
from fish_core.params import AgentParams

pytestmark = pytest.mark.timeout(180)

SHAPE = AgentParams().q_shape  # (10, 10, 5)
FINITE = st.floats(-1e6, 1e6, allow_nan=False)
YAML_SCALAR = st.one_of(
    st.none(), st.booleans(), st.integers(-(10**6), 10**6), st.floats(), st.text(max_size=8)
)
YAML_VALUE = st.recursive(
    YAML_SCALAR,
    lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(max_size=8), c, max_size=4)),
    max_leaves=12,
)
NASTY_BYTES = st.one_of(
    st.binary(max_size=600),
    st.sampled_from(
        [
            b'\xff\xfe\x00\x01',
            b'[' * 3000 + b']' * 3000,
            b'a: &x [*x]',
            b'!!python/object:os.system {}',
            b'{' * 20,
            b'---\n...\n---\n',
            b'\x00' * 64,
            'é: ü'.encode('latin-1'),
        ]
    ),
)


def load_or_none(load, path, error):
    """What load(path) returns, or None when it refuses the file with ``error`` (which must name it)."""
    try:
        return load(path)
    except error as err:
        assert str(path) in str(err)
        return None


def npy(shape, dtype='<f8', data=None, fortran=False):
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {'descr': dtype, 'fortran_order': fortran, 'shape': shape})
    return buf.getvalue() + (data if data is not None else b'')


def zip_bomb(shape, chunk=1 << 22):
    """A compressed .npz whose q.npy really holds prod(shape) float64 zeros (written in chunks: the
    test itself never holds them), a few hundred kB on disk for hundreds of MB declared."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, 'w', zipfile.ZIP_DEFLATED) as z:
        with z.open('q.npy', 'w', force_zip64=True) as fh:
            fh.write(npy(shape))
            left = 8 * math.prod(shape)
            zeros = bytes(chunk)
            while left > 0:
                fh.write(zeros[: min(chunk, left)])
                left -= chunk
    return buf.getvalue()


def zip_of(members, compress=False):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, 'w', zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as z:
        for name, payload in members.items():
            z.writestr(name, payload)
    return buf.getvalue()


def mutate(data, draw_ops):
    """Apply (kind, position, byte) edits to bytes: truncate, flip a byte, insert, delete."""
    out = bytearray(data)
    for kind, pos, byte in draw_ops:
        if not out:
            break
        i = pos % len(out)
        if kind == 'truncate':
            del out[i:]
        elif kind == 'flip':
            out[i] ^= byte or 1
        elif kind == 'insert':
            out.insert(i, byte)
        else:
            del out[i]
    return bytes(out)


EDITS = st.lists(
    st.tuples(
        st.sampled_from(['truncate', 'flip', 'insert', 'delete']), st.integers(0, 10**6), st.integers(0, 255)
    ),
    min_size=1,
    max_size=4,
)


# --- calibration -------------------------------------------------------------------------------------
@given(
    content=st.one_of(
        NASTY_BYTES,
        YAML_VALUE.map(lambda v: yaml.safe_dump(v).encode()),
        st.dictionaries(
            st.sampled_from(list('abcdefgh') + ['camera_size', 'display_size', 'notes', 'zz']),
            YAML_VALUE,
            max_size=6,
        ).map(lambda v: yaml.safe_dump(v).encode()),
    )
)
@example(content=b'camera_size: [a, b]\n')
@example(content=b'camera_size: ab\n')
@example(content=b'a: .nan\n')
@example(content=b'display_size: [100000, 100000]\n')
def test_load_calibration_gives_a_calibration_or_an_error_naming_the_file(tmp_path_factory, content):
    path = tmp_path_factory.mktemp('cal') / 'calibration.yaml'
    path.write_bytes(content)
    cal = load_or_none(load_calibration, path, CalibrationError)
    if cal is None:
        assert path.read_bytes() == content  # never rewritten
        return
    assert isinstance(cal, Calibration)
    assert all(math.isfinite(getattr(cal, k)) for k in 'abcdefgh')


@given(
    a=FINITE.filter(lambda v: v != 0),
    b=FINITE,
    g=FINITE.filter(lambda v: v != 0),
    camera=st.tuples(st.integers(1, 16384), st.integers(1, 16384)),
    display=st.tuples(st.integers(1, 16384), st.integers(1, 16384)),
    notes=st.dictionaries(st.text(max_size=6), st.one_of(st.integers(), st.text(max_size=6)), max_size=3),
)
def test_calibration_save_load_round_trip(tmp_path_factory, a, b, g, camera, display, notes):
    path = tmp_path_factory.mktemp('cal') / 'calibration.yaml'
    cal = Calibration(a=a, b=b, g=g, camera_size=camera, display_size=display, notes=notes)
    save_calibration(path, cal)
    assert load_calibration(path) == cal


@given(edits=EDITS)
def test_corrupted_calibration_file_is_refused_or_still_a_valid_calibration(tmp_path_factory, edits):
    path = tmp_path_factory.mktemp('cal') / 'calibration.yaml'
    save_calibration(path, Calibration.for_sizes((640, 540), (1366, 768)))
    path.write_bytes(mutate(path.read_bytes(), edits))
    cal = load_or_none(load_calibration, path, CalibrationError)
    if cal is None:
        return
    assert isinstance(cal, Calibration)


def test_calibration_directory_and_missing_file(tmp_path):
    for path in (tmp_path, tmp_path / 'missing.yaml'):
        with pytest.raises(CalibrationError, match=str(path)):
            load_calibration(path)


# --- Q tables and checkpoints (.npz) -----------------------------------------------------------------
BOMB = zip_bomb((2**25,))


def hostile_npz():
    """Bytes of .npz-like files: valid tables of other shapes and dtypes, pickled object arrays, NaN,
    huge declared shapes, truncated data, non-.npy members, metadata of every kind."""
    q_arrays = st.one_of(
        st.just(np.zeros(SHAPE)),
        st.just(np.full(SHAPE, np.nan)),
        st.just(np.full(SHAPE, np.inf)),
        st.just(np.zeros((10, 10, 3))),
        st.just(np.zeros(SHAPE, np.float32)),
        st.just(np.zeros(SHAPE, np.int16)),
        st.just(np.zeros(SHAPE, complex)),
        st.just(np.array('text')),
        st.just(np.zeros(0)),
        st.just(np.zeros(SHAPE, bool)),
    )

    def saved(q, meta):
        buf = io.BytesIO()
        arrays = {'q': q}
        if meta is not None:
            arrays['meta'] = np.array(meta)
        np.savez(buf, **arrays)
        return buf.getvalue()

    metas = st.one_of(
        st.none(),
        st.just('{}'),
        st.just('[1, 2]'),
        st.just('not json'),
        st.just('"text"'),
        st.just(json.dumps({'source': 'q_agent', 'train_steps_done': 'many', 'train_steps': 10})),
        st.just(json.dumps({'source': 'q_agent', 'train_steps_done': -3, 'train_steps': 10})),
        YAML_VALUE.map(json.dumps),
    )
    objects = st.just(zip_of({'q.npy': npy(SHAPE, '|O', b'\x80\x04N.')}))
    huge = st.sampled_from([(2**40,), (2**20, 2**20), (10, 10, 2**30), (2**62, 4)]).map(
        lambda shape: zip_of({'q.npy': npy(shape, '<f8', b'\x00' * 64)})
    )
    bomb = st.builds(lambda: BOMB)
    odd = st.sampled_from(
        [
            zip_of({'q.npy': npy(SHAPE, '<f8', b'\x00' * 100)}),  # truncated data
            zip_of({'q.npy': npy(SHAPE, '<f8', bytes(4000), fortran=True)}),  # Fortran order
            zip_of({'q.txt': b'0' * 10}),
            zip_of({'q.npy': b'\x93NUMPY\x09\x00'}),  # not .npy
            zip_of({}),
            b'PK\x03\x04garbage',
            b'\x93NUMPY\x01\x00v\x00' + b' ' * 118,
        ]
    )
    valid = st.builds(saved, q_arrays, metas)
    return st.one_of(
        valid,
        objects,
        huge,
        bomb,
        odd,
        st.binary(max_size=300),
        st.tuples(valid, EDITS).map(lambda v: mutate(*v)),
    )


@given(content=hostile_npz(), expect_shape=st.booleans())
def test_load_q_gives_a_finite_table_or_an_error_naming_the_file(tmp_path_factory, content, expect_shape):
    path = tmp_path_factory.mktemp('q') / 'q.npz'
    path.write_bytes(content)
    tracemalloc.start()
    try:
        loaded = load_or_none(lambda p: load_q(p, expected_shape=SHAPE if expect_shape else None), path,
                              QTableError)
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < 80 * 1024 * 1024  # at most the 64 MB a model file may declare (never the 2**40 claimed)
    assert path.read_bytes() == content  # reading never changes the file
    if loaded is None:
        return
    q, meta = loaded
    assert q.dtype == np.float64 and np.all(np.isfinite(q)) and isinstance(meta, dict)
    if expect_shape:
        assert q.shape == SHAPE


@given(
    q=arrays(np.float64, SHAPE, elements=FINITE),
    meta=st.dictionaries(
        st.text(max_size=8), st.one_of(st.integers(), FINITE, st.text(max_size=8)), max_size=4
    ),
)
def test_q_table_round_trip(tmp_path_factory, q, meta):
    path = tmp_path_factory.mktemp('q') / 'q.npz'
    save_q(path, q, meta)
    q2, meta2 = load_q(path, SHAPE)
    np.testing.assert_array_equal(q2, q)
    assert meta2 == meta


@given(content=hostile_npz())
def test_agent_table_loading_refuses_what_it_cannot_resume_from(tmp_path_factory, content):
    from q_agent.agent_core import load_table, resume_count

    path = tmp_path_factory.mktemp('q') / 'ck.npz'
    path.write_bytes(content)
    loaded = load_or_none(lambda p: load_table(p, AgentParams()), path, QTableError)
    if loaded is None:
        return
    q, meta = loaded
    assert q.shape == SHAPE and resume_count(meta, 10) >= 0


@given(bad=st.sampled_from([np.nan, np.inf, -np.inf]), index=st.integers(0, 499))
def test_write_checkpoint_never_replaces_the_last_good_file_with_a_bad_table(tmp_path_factory, bad, index):
    from q_agent.agent_core import write_checkpoint

    path = tmp_path_factory.mktemp('q') / 'ck.npz'
    write_checkpoint(path, np.ones(SHAPE), {'source': 'q_agent', 'train_steps_done': 3, 'train_steps': 10})
    good = path.read_bytes()
    q = np.ones(SHAPE)
    q.flat[index] = bad
    with pytest.raises(QTableError, match=str(path)):
        write_checkpoint(path, q, {})
    assert path.read_bytes() == good and sorted(p.name for p in path.parent.iterdir()) == ['ck.npz']


def test_npz_with_a_pickled_object_array_is_refused_before_unpickling(tmp_path):
    path = tmp_path / 'evil.npz'
    np.savez(path, q=np.array([{'a': 1}, None], dtype=object))
    with pytest.raises(NpzError, match='Python objects'):
        read_npz(path)
    with pytest.raises(QTableError, match='evil.npz'):
        load_q(path)


def test_npz_bomb_is_refused_from_its_header(tmp_path):
    path = tmp_path / 'bomb.npz'
    path.write_bytes(BOMB)  # 256 MB of zeros in a few hundred kB
    assert path.stat().st_size < 2 * 1024 * 1024
    tracemalloc.start()
    with pytest.raises(QTableError, match='larger|more than'):
        load_q(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 10 * 1024 * 1024


# --- the tracker's LUT and background ------------------------------------------------------------------
@pytest.fixture(scope='module')
def lut_bytes(tmp_path_factory):
    from fish_vision.classifier import N_COLOURS, ColourLut

    table = np.zeros(N_COLOURS, bool)
    table[::7] = True
    path = tmp_path_factory.mktemp('lut') / 'lut.npz'
    ColourLut(table, model_digest='abc').save(path)
    return path.read_bytes(), table


@given(edits=EDITS, other=st.one_of(st.none(), hostile_npz()))
@example(edits=[('truncate', 1000, 0)], other=None)
def test_colour_lut_load_gives_the_table_or_a_model_error_naming_the_file(
    tmp_path_factory, lut_bytes, edits, other
):
    from fish_vision.classifier import ColourLut, ModelError

    good, table = lut_bytes
    content = mutate(good, edits) if other is None else other
    path = tmp_path_factory.mktemp('lut') / 'lut.npz'
    path.write_bytes(content)
    lut = load_or_none(ColourLut.load, path, ModelError)
    if lut is None:
        return
    # a byte flip inside the compressed stream is caught by the zip CRC, so what loads is the table
    np.testing.assert_array_equal(lut.table, table)


def test_colour_lut_of_the_wrong_kind_or_size(tmp_path):
    from fish_vision.classifier import LUT_KIND, ColourLut, ModelError

    for name, contents, needle in [
        ('kind.npz', dict(kind=np.array('other'), bits=np.zeros(2**21, np.uint8)), 'kind'),
        ('size.npz', dict(kind=np.array(LUT_KIND), bits=np.zeros(10, np.uint8)), 'bytes'),
        ('none.npz', dict(kind=np.array(LUT_KIND)), 'lacks'),
    ]:
        np.savez(tmp_path / name, **contents)
        with pytest.raises(ModelError, match=needle):
            ColourLut.load(tmp_path / name)


def png(width, height, idat=b'', crc_ok=True):
    def chunk(kind, data):
        crc = zlib.crc32(kind + data) ^ (0 if crc_ok else 1)
        return struct.pack('>I', len(data)) + kind + data + struct.pack('>I', crc)

    ihdr = struct.pack('>IIBBBBB', width, height, 8, 2, 0, 0, 0)
    return (
        b'\x89PNG\r\n\x1a\n'
        + chunk(b'IHDR', ihdr)
        + chunk(b'IDAT', zlib.compress(idat))
        + chunk(b'IEND', b'')
    )


@pytest.fixture(scope='module')
def background_png():
    import cv2

    img = np.random.default_rng(1).integers(0, 256, (60, 80, 3), dtype=np.uint8)
    ok, buf = cv2.imencode('.png', img)
    return buf.tobytes(), img


@given(
    content=st.one_of(
        st.tuples(st.just(None), EDITS),
        st.binary(max_size=400).map(lambda b: (b, None)),
        st.sampled_from(
            [
                png(100000, 100000),
                png(2**31 - 1, 2),
                png(30000, 30000, b'\x00' * 90001),
                png(10, 10, b'\x00' * 5),
                png(10, 10, b'\x00' * 310, crc_ok=False),
            ]
        ).map(lambda b: (b, None)),
    )
)
def test_load_background_gives_an_image_or_a_frame_error_naming_the_file(
    tmp_path_factory, background_png, content
):
    from fish_core.image import FrameError
    from fish_vision.background import load_background

    good, img = background_png
    raw, edits = content
    data = mutate(good, edits) if raw is None else raw
    path = tmp_path_factory.mktemp('bg') / 'background.png'
    path.write_bytes(data)
    tracemalloc.start()
    try:
        bg = load_or_none(load_background, path, FrameError)
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < 64 * 1024 * 1024
    if bg is not None:
        assert bg.ndim == 3 and bg.shape[2] == 3 and bg.dtype == np.uint8


def test_background_claiming_gigapixels_is_refused_before_decoding(tmp_path):
    from fish_core.image import FrameError
    from fish_vision.background import load_background

    path = tmp_path / 'bomb.png'
    path.write_bytes(png(40000, 40000, bytes(40001)))
    with pytest.raises(FrameError, match='40000x40000'):
        load_background(path)


# --- graph configurations and protocol files ---------------------------------------------------------
NODE = st.fixed_dictionaries(
    {
        'package': st.one_of(st.text(max_size=6), st.integers(), st.none()),
        'executable': st.one_of(st.text(max_size=6), st.none()),
    },
    optional={'name': YAML_VALUE, 'parameters': YAML_VALUE, 'args': YAML_VALUE, 'respawn': YAML_VALUE},
)
CONFIG = st.fixed_dictionaries(
    {'nodes': st.one_of(st.lists(NODE, max_size=3), YAML_VALUE)},
    optional={
        'description': YAML_VALUE,
        'use_sim_time': YAML_VALUE,
        'record': YAML_VALUE,
        'env': YAML_VALUE,
        'extra': YAML_VALUE,
    },
)


@given(
    content=st.one_of(
        NASTY_BYTES,
        CONFIG.map(lambda v: yaml.safe_dump(v).encode()),
        YAML_VALUE.map(lambda v: yaml.safe_dump(v).encode()),
    )
)
@example(content=b'nodes: [{package: a, executable: b}]\nrecord: 5\n')
@example(content=b'\xff\xfe\x00nodes')
@example(content=b'[' * 5000 + b']' * 5000)
def test_graph_load_config_gives_a_configuration_or_a_graph_error(tmp_path_factory, content):
    from fishrig_tools.graph import GraphError, load_config

    path = tmp_path_factory.mktemp('graph') / 'config.yaml'
    path.write_bytes(content)
    config = load_or_none(lambda p: load_config(str(p)), path, GraphError)
    if config is None:
        return
    assert config['nodes'] and all(n['package'] and n['executable'] for n in config['nodes'])
    assert isinstance(config['use_sim_time'], bool) and isinstance(config['record']['args'], list)


def test_every_shipped_graph_configuration_loads():
    from fishrig_tools.graph import available_configs, load_config

    assert available_configs()
    for name in available_configs():
        assert load_config(name)['nodes']


PHASE = st.fixed_dictionaries(
    {
        'name': st.one_of(st.text(max_size=6), st.integers(), st.none()),
        'mode': st.one_of(st.sampled_from(['train', 'learned', 'no_stimulus']), YAML_VALUE),
        'steps': st.one_of(st.integers(-3, 100), st.floats(), YAML_VALUE),
    },
    optional={
        'recorded': YAML_VALUE,
        'switch_every': YAML_VALUE,
        'rest': YAML_VALUE,
        'direction': st.one_of(st.sampled_from([1, -1, 1.0, True, 0]), YAML_VALUE),
    },
)
PROTOCOL = st.fixed_dictionaries(
    {'phases': st.one_of(st.lists(PHASE, max_size=3), YAML_VALUE)},
    optional={
        'name': YAML_VALUE,
        'switch_every': YAML_VALUE,
        'warm_start': st.one_of(
            YAML_VALUE,
            st.fixed_dictionaries(
                {}, optional={'p_ignore': YAML_VALUE, 'steps': YAML_VALUE, 'switch_every': YAML_VALUE}
            ),
        ),
    },
)


@given(data=st.one_of(PROTOCOL, YAML_VALUE))
def test_parse_protocol_gives_a_protocol_or_a_protocol_file_error(data):
    from fish_core.policies import POLICIES
    from fishrig_tools.protocol_plan import ProtocolFileError, make_plan, parse_protocol

    try:
        protocol = parse_protocol(data, 'protocol file x.yaml')
    except ProtocolFileError as err:
        assert 'protocol file x.yaml' in str(err)
        return
    for phase in protocol.phases:
        assert phase.mode in POLICIES and type(phase.steps) is int and phase.steps >= 1
        assert type(phase.direction) is int and phase.direction in (1, -1)
    plan, k = make_plan(protocol)
    assert plan and type(k) is int


@given(content=st.one_of(NASTY_BYTES, PROTOCOL.map(lambda v: yaml.safe_dump(v).encode())))
@example(content=b'\xff\xfe\x00phases')
@example(content=b'[' * 5000 + b']' * 5000)
def test_load_protocol_names_the_file(tmp_path_factory, content):
    from fishrig_tools.protocol_plan import ProtocolFileError, load_protocol

    path = tmp_path_factory.mktemp('protocol') / 'protocol.yaml'
    path.write_bytes(content)
    load_or_none(load_protocol, path, ProtocolFileError)
