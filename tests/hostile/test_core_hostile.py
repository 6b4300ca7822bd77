"""Property-based tests (hypothesis) of the pure core on hostile values: image conversion, cells and
reward, the school model, the simulated school's core, the reference trajectory, the calibration
object and the validation helpers. Each property: a clear error of the module's own type (FrameError,
ParameterError, CalibrationError) naming what is wrong, or a correct result; never another exception,
a hang or a huge allocation."""

import math
import tracemalloc
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import assume, example, given
from hypothesis import strategies as st

from fish_core import cells, validate
from fish_core.calibration import MAX_SIDE, Calibration, CalibrationError
from fish_core.image import FrameError, fill_image, image_to_bgr
from fish_core.params import ParameterError, SchoolParams
from fish_core.reference import ReferenceSim, Trajectory, run_policy
from fish_core.school import SchoolModel
from fish_core.virtual import LagMotion

pytestmark = pytest.mark.timeout(120)

ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
HUGE = 2**40


# --- fish_core.image ---------------------------------------------------------------------------------
ENCODINGS = st.sampled_from(['bgr8', 'rgb8', 'mono8', 'bgra8', '', 'BGR8', '16UC1', 'bgr8\x00', 'yuv422'])
DIMENSION = st.one_of(st.integers(0, 64), st.integers(0, 2**32 - 1), st.sampled_from([2**31, 2**32 - 1]))


@given(width=DIMENSION, height=DIMENSION, step=DIMENSION, encoding=ENCODINGS, data=st.binary(max_size=4096))
@example(width=2**32 - 1, height=2**32 - 1, step=2**32 - 1, encoding='bgr8', data=b'\x00' * 30)
@example(width=10, height=10, step=30, encoding='bgr8', data=b'\x00' * 299)
@example(width=0, height=5, step=0, encoding='bgr8', data=b'')
def test_image_to_bgr_raises_frame_error_or_returns_the_frame_without_large_allocations(
    width, height, step, encoding, data
):
    msg = SimpleNamespace(width=width, height=height, step=step, encoding=encoding, data=data)
    tracemalloc.start()
    try:
        frame = image_to_bgr(msg)
    except FrameError as err:
        frame = None
        assert err.kind in ('empty', 'encoding', 'geometry', 'short') and str(err)
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < 1024 * 1024  # never more than the data (here <= 4 kB) plus bookkeeping
    if frame is None:
        return
    assert encoding in ('bgr8', 'rgb8') and frame.shape == (height, width, 3) and frame.dtype == np.uint8
    rows = np.frombuffer(data, np.uint8)[: step * height].reshape(height, step)[:, : 3 * width]
    expect = rows.reshape(height, width, 3)
    np.testing.assert_array_equal(frame, expect if encoding == 'bgr8' else expect[:, :, ::-1])


@given(
    dims=st.tuples(st.integers(1, 40), st.integers(1, 40)),
    pad=st.integers(0, 7),
    seed=st.integers(0, 2**32 - 1),
    view=st.booleans(),
)
@example(dims=(1, 1), pad=1, seed=0, view=True)
def test_image_round_trip_with_any_row_padding(dims, pad, seed, view):
    h, w = dims
    padded = np.random.default_rng(seed).integers(0, 256, (h, w + pad, 3), dtype=np.uint8)
    img = padded[:, :w]
    # a message with padded rows (step = 3 (w + pad)) reads back as the image
    msg = SimpleNamespace(width=w, height=h, step=3 * (w + pad), encoding='bgr8', data=padded.tobytes())
    np.testing.assert_array_equal(image_to_bgr(msg), img)
    # and fill_image of any view (found here: a one-row view had step = its parent's row length)
    msg = fill_image(SimpleNamespace(), img if view else np.ascontiguousarray(img))
    assert msg.step == 3 * w and len(msg.data) == 3 * w * h
    np.testing.assert_array_equal(image_to_bgr(msg), img)


@pytest.mark.parametrize('field,value', [('width', -1), ('height', 2.5), ('step', None), ('width', True)])
def test_image_geometry_of_the_wrong_type_is_a_frame_error(field, value):
    msg = fill_image(SimpleNamespace(), np.zeros((4, 4, 3), np.uint8))
    setattr(msg, field, value)
    with pytest.raises(FrameError, match=field):
        image_to_bgr(msg)


def test_image_data_that_is_no_buffer_is_a_frame_error():
    msg = fill_image(SimpleNamespace(), np.zeros((2, 2, 3), np.uint8))
    msg.data = [0] * 12
    with pytest.raises(FrameError, match='byte buffer'):
        image_to_bgr(msg)


# --- fish_core.cells -----------------------------------------------------------------------------------
@given(x=ANY_FLOAT, direction=st.sampled_from([1, -1]), num_cells=st.integers(2, 1000))
def test_cell_of_and_reward_agree_on_what_they_accept(x, direction, num_cells):
    if not math.isfinite(x):
        with pytest.raises(ParameterError, match='x'):
            cells.cell_of(x, direction, num_cells)
        with pytest.raises(ParameterError, match='x_real'):
            cells.reward(x, direction)
        return
    w = cells.cell_of(x, direction, num_cells)
    r = cells.reward(x, direction)
    assert 0 <= w < num_cells and -1.0 <= r <= 1.0


def test_reward_of_nan_is_refused_like_cell_of():
    # found in review: reward(NaN) returned NaN while cell_of(NaN) raised a bare ValueError
    with pytest.raises(ParameterError, match='x_real must be a finite'):
        cells.reward(float('nan'), 1)
    with pytest.raises(ParameterError, match='x must be a finite'):
        cells.cell_of(float('nan'), 1, 10)


@pytest.mark.parametrize('value', ['0.5', b'0.5', None, [0.5]])
def test_cell_of_refuses_what_is_not_a_number(value):
    with pytest.raises(ParameterError):
        cells.cell_of(value, 1, 10)


# --- fish_core.school ----------------------------------------------------------------------------------
@pytest.mark.timeout(20)
@pytest.mark.parametrize('dt', [math.inf, math.nan, -math.inf, -1.0])
def test_school_advance_refuses_non_finite_dt_instead_of_hanging(dt):
    # found in review: advance(inf) and advance(nan) looped forever
    school = SchoolModel(SchoolParams(), np.random.default_rng(0))
    with pytest.raises(ParameterError, match='dt'):
        school.advance(dt, None)
    assert school.position == (0.5, 0.5)


VIRTUAL = st.one_of(st.none(), st.tuples(ANY_FLOAT, ANY_FLOAT))


@given(steps=st.lists(st.tuples(st.floats(0.0, 5.0), VIRTUAL), max_size=30), seed=st.integers(0, 2**16))
def test_school_stays_in_the_viewport_whatever_the_virtual_group_claims(steps, seed):
    school = SchoolModel(SchoolParams(), np.random.default_rng(seed))
    for dt, v in steps:
        x, y = school.advance(dt, v)
        assert 0.0 <= x <= 1.0 and 0.0 <= y <= 1.0


@given(x0=st.tuples(ANY_FLOAT, ANY_FLOAT))
def test_school_start_outside_the_viewport_is_refused(x0):
    assume(not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in x0))
    with pytest.raises(ParameterError, match='x0'):
        SchoolModel(SchoolParams(), np.random.default_rng(0), x0=x0)


# --- fish_sim.core ---------------------------------------------------------------------------------------
@given(inputs=st.lists(st.tuples(ANY_FLOAT, ANY_FLOAT), max_size=20))
def test_sim_core_ignores_unusable_virtual_positions(inputs):
    from fish_sim.core import SimCore, VirtualInput

    core = SimCore(SchoolParams(), 10.0, 0)
    virtual = VirtualInput(0.5)
    for x, y in inputs:
        bad = virtual.update(x, y, core.time)
        usable = validate.point_problem(x, y) is None
        assert (bad is None) == usable
        if usable:
            assert virtual.get(core.time) == (x, y)
        core.tick(virtual.get(core.time))
        px, py = core.position
        assert 0.0 <= px <= 1.0 and 0.0 <= py <= 1.0


@pytest.mark.timeout(20)
@pytest.mark.parametrize('dt', [math.inf, math.nan])
def test_sim_core_variable_step_refuses_non_finite_dt(dt):
    from fish_sim.core import SimCore

    with pytest.raises(ParameterError, match='dt'):
        SimCore(SchoolParams(), 10.0, 0).advance(dt, None)


LAW = st.builds(
    LagMotion,
    t0=ANY_FLOAT,
    x0=ANY_FLOAT,
    y0=ANY_FLOAT,
    tx=ANY_FLOAT,
    ty=ANY_FLOAT,
    inv_tau=ANY_FLOAT,
    visible=st.booleans(),
)


@given(
    laws=st.lists(LAW, max_size=6),
    participants=st.lists(st.text(max_size=8), max_size=4),
    stamps=st.lists(ANY_FLOAT, max_size=4),
)
def test_strict_lockstep_takes_only_usable_answers_and_the_school_stays_in_the_viewport(
    laws, participants, stamps
):
    from fish_sim.core import SimCore, StrictLockstep

    core = SimCore(SchoolParams(), 10.0, 0)
    strict = StrictLockstep(core, 1.0, participants=('protocol',))
    start = LagMotion(0.0, 0.5, 0.5, 0.5, 0.5, 3.0, True)
    assert strict.on_motion(start) is None and strict.on_done('protocol', 0.0) is None
    assert strict.next_ticks() == [(1.0, False)]
    for law in laws:
        bad = strict.on_motion(law)
        assert (bad is None) == (validate.motion_problem(law) is None and law.t0 <= 1.0 + 1e-6)
    for who, t in zip(participants, stamps):
        bad = strict.on_done(who, t)
        assert (bad is None) == (who == 'protocol' and math.isfinite(t) and 0.0 <= t <= 1.0 + 1e-6)
    # the real answers for boundary 1 arrive last: the clock moves on and the school stays inside
    strict.on_motion(LagMotion(1.0, 0.5, 0.5, 0.9, 0.5, 3.0, True))
    strict.on_done('protocol', 1.0)
    ticks = strict.next_ticks()
    assert [t for t, _ in ticks] == pytest.approx([1.1 + 0.1 * i for i in range(10)])
    for _ in ticks:
        core.tick(strict.tick_motion())
        x, y = core.position
        assert 0.0 <= x <= 1.0 and 0.0 <= y <= 1.0


def test_a_resumed_strict_sim_takes_answers_to_its_boundary_that_came_before_it_published_it():
    # found by a 2 h soak: fish_sim killed right after boundary 164 s; the respawned sim got the
    # recorder's lockstep/done for 164 s from the topic's history before publishing 164 s again, took
    # it for a future stamp and waited for ever (the recorder answers each step once)
    from fish_sim.core import SimCore, StrictLockstep

    core = SimCore(SchoolParams(), 10.0, 0)
    strict = StrictLockstep(core, 1.0, participants=('record',))
    strict.resume(1640)
    assert strict.on_done('record', 164.0) is None                 # early, from the history
    assert strict.on_motion(LagMotion(164.0, 0.5, 0.5, 0.6, 0.5, 3.0, True)) is None
    assert strict.on_done('record', 165.0) is not None             # a boundary it never reached
    assert strict.next_ticks() == [(164.0, False)]                 # publishes 164 s again ...
    ticks = strict.next_ticks()                                    # ... and moves on at once
    assert [t for t, _ in ticks] == pytest.approx([164.1 + 0.1 * i for i in range(10)])


# --- fish_core.reference ---------------------------------------------------------------------------------
def test_empty_trajectory_as_arrays():
    # found in review: Trajectory().as_arrays() raised (reshape of an empty array with -1)
    states, actions, rewards = Trajectory().as_arrays()
    assert states.shape == (0, 0) and actions.shape == (0,) and rewards.shape == (0,)


@given(n=st.integers(0, 20), seed=st.integers(0, 100))
def test_trajectory_arrays_have_one_row_per_step(n, seed):
    rec = Trajectory()
    run_policy(ReferenceSim(rng=np.random.default_rng(seed)), 'random', n, record=rec)
    states, actions, rewards = rec.as_arrays()
    assert states.shape == ((n, 2) if n else (0, 0)) and actions.shape == rewards.shape == (n,)


# --- fish_core.calibration (the object; files are in test_files_hostile.py) ---------------------------
CONSTANT = st.one_of(ANY_FLOAT, st.integers(-10, 10), st.booleans(), st.text(max_size=3), st.none())
SIZE = st.one_of(
    st.tuples(st.integers(-5, MAX_SIDE + 5), st.integers(-5, MAX_SIDE + 5)),
    st.lists(
        st.one_of(st.integers(1, 4000), st.floats(1, 4000), st.booleans(), st.text(max_size=2)), max_size=3
    ),
    st.text(max_size=3),
    st.integers(),
    st.none(),
)


@given(a=CONSTANT, e=CONSTANT, camera_size=SIZE, display_size=SIZE)
def test_calibration_accepts_only_finite_numbers_and_integer_sizes(a, e, camera_size, display_size):
    def good_constant(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v != 0

    def good_size(s):
        return (
            isinstance(s, (list, tuple))
            and len(s) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_SIDE for v in s)
        )

    ok = good_constant(a) and good_constant(e) and good_size(camera_size) and good_size(display_size)
    try:
        cal = Calibration(a=a, e=e, camera_size=camera_size, display_size=display_size)
    except CalibrationError as err:
        assert not ok, err
        return
    assert ok
    assert isinstance(cal.a, float) and cal.camera_size == tuple(camera_size)
    assert all(type(v) is int for v in cal.camera_size + cal.display_size)


@pytest.mark.parametrize(
    'kwargs,needle',
    [
        (dict(a=True), 'constant a'),
        (dict(h=False), 'constant h'),
        (dict(camera_size=(1280.0, 1080)), 'camera_size'),
        (dict(display_size=(1366, 768.5)), 'display_size'),
        (dict(camera_size=('1280', '1080')), 'camera_size'),
        (dict(camera_size=(True, True)), 'camera_size'),
        (dict(display_size=(100000, 100000)), 'display_size'),
        (dict(notes=[1]), 'notes'),
    ],
)
def test_calibration_refusals_found_in_review(kwargs, needle):
    # found in review: a=True was taken as the number 1, and sizes were not checked to be integers
    with pytest.raises(CalibrationError, match=needle):
        Calibration(**kwargs)


# --- fish_core.validate ------------------------------------------------------------------------------------
@given(x=ANY_FLOAT, y=ANY_FLOAT)
def test_point_problem_names_the_problem(x, y):
    bad = validate.point_problem(x, y, 'school/centroid')
    inside = all(math.isfinite(v) and -0.5 <= v <= 1.5 for v in (x, y))
    assert (bad is None) == inside
    if bad is not None:
        assert bad.kind in ('nan', 'infinite', 'outside') and 'school/centroid' in bad.message


@given(dw=st.integers(-128, 127), num_cells=st.integers(2, 200))
def test_action_problem_is_the_range_a_w_cell_viewport_allows(dw, num_cells):
    assert (validate.action_problem(dw, num_cells) is None) == (abs(dw) <= num_cells - 1)


STEP = st.builds(
    SimpleNamespace,
    mode=st.one_of(st.sampled_from(['train', 'learned', 'no_stimulus', 'random']), st.text(max_size=12)),
    direction=st.integers(-128, 127),
    x_target=ANY_FLOAT,
    y_target=ANY_FLOAT,
)


@given(step=STEP)
def test_agent_step_problem(step):
    bad = validate.agent_step_problem(step)
    from fish_core.policies import POLICIES

    ok = step.mode in POLICIES and (
        step.mode == 'no_stimulus' or validate.point_problem(step.x_target, step.y_target) is None
    )
    assert (bad is None) == ok
    if bad is not None:
        assert bad.message.startswith('agent/step')


def test_input_guard_throttles_per_topic_and_kind_and_counts():
    from fish_node import InputGuard

    lines, now = [], [0.0]
    guard = InputGuard(SimpleNamespace(warning=lines.append), period=10.0, clock=lambda: now[0])
    for _ in range(5):
        guard.reject('camera/image_raw', FrameError('unsupported encoding', 'encoding'), 'frame skipped')
    guard.reject('camera/image_raw', FrameError('too short', 'short'), 'frame skipped')
    guard.reject('agent/action', validate.action_problem(127, 10))
    assert (
        len(lines) == 3
        and lines[0] == 'camera/image_raw: frame skipped: unsupported encoding (1 such message so far)'
    )
    assert 'agent/action: malformed message ignored: action 127 is out of range' in lines[2]
    now[0] = 10.0
    guard.reject('camera/image_raw', FrameError('unsupported encoding', 'encoding'), 'frame skipped')
    assert len(lines) == 4 and lines[3].endswith('(6 such messages so far)')
    assert guard.total == 8
    assert guard.summary() == 'agent/action 1 (action 1); camera/image_raw 7 (encoding 6, short 1)'
