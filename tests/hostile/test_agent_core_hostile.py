"""Property-based tests (hypothesis) of the agent's core (q_agent.agent_core.AgentCore) fed hostile
observations: NaN, infinite and huge centroids, stamps far in the future or the past or negative,
interleaved with good ones, mode requests with any string. The core never raises (except
ParameterError for an unknown mode), never hangs, says why it ignored an input, and every step it
takes is a valid fish_msgs/AgentStep (every field assignable to the message, whose setters check
the int8/uint8 ranges) with finite values where the message promises them."""

import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from fish_core import agent_step
from fish_core.params import ParameterError
from fish_core.policies import POLICIES
from q_agent.agent_core import AgentConfig, AgentCore, StepRecord

pytestmark = pytest.mark.timeout(180)

COORD = st.one_of(
    st.floats(-0.2, 1.2),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e300, -1e300, 5.0, -3.0]),
)
STAMP_OFFSET = st.one_of(st.floats(-0.2, 0.2), st.sampled_from([1e9, 2.0**31, -1e9, -5.0, math.nan, 1e300]))
EVENT = st.one_of(
    st.tuples(st.just('centroid'), COORD, COORD, STAMP_OFFSET),
    st.tuples(st.just('virtual'), COORD, COORD, STAMP_OFFSET),
    st.tuples(st.just('tick'), st.just(0.0), st.just(0.0), st.just(0.0)),
    st.tuples(
        st.just('mode'), st.just(0.0), st.just(0.0), st.one_of(st.sampled_from(POLICIES), st.text(max_size=6))
    ),
)


def to_message(rec: StepRecord):
    """The record as the node publishes it: every AgentStep field set from the record."""
    from fish_msgs.msg import AgentStep

    return agent_step.to_message(rec, AgentStep())


@given(
    events=st.lists(EVENT, max_size=60),
    strict=st.booleans(),
    variant=st.sampled_from(['paper', 'heading']),
    seed=st.integers(0, 1000),
)
@example(
    events=[('centroid', 0.5, 0.5, 0.0), ('centroid', 0.5, 0.5, 1e9), ('centroid', 0.5, 0.5, 0.1)],
    strict=False,
    variant='paper',
    seed=0,
)
def test_agent_core_survives_any_observation_and_every_step_is_a_valid_agent_step(
    events, strict, variant, seed
):
    from fish_core.virtual import LagMotion

    core = AgentCore(
        AgentConfig(mode='train', train_steps=50, strict_lockstep=strict, state_variant=variant),
        np.random.default_rng(seed),
    )
    if strict:
        core.on_motion(LagMotion(0.0, 0.5, 0.5, 0.5, 0.5, 1.0, True))
    now = 1.0
    for kind, x, y, extra in events:
        now += 0.1
        if kind == 'mode':
            if extra in POLICIES:
                core.request_mode(extra)
            else:
                with pytest.raises(ParameterError, match='mode'):
                    core.request_mode(extra)
            continue
        if kind == 'tick':
            core.tick(now)
            continue
        stamp = now + extra
        if kind == 'virtual':
            core.on_virtual(x, y, stamp, now)
            continue
        taken = core.step_count
        rec, missed = core.on_centroid(x, y, stamp, now)
        usable = (
            all(math.isfinite(v) and -0.5 <= v <= 1.5 for v in (x, y))
            and math.isfinite(stamp)
            and 0.0 <= stamp <= now + core.future_limit
        )
        if not usable:
            assert rec is None and core.step_count == taken
            nan_in_strict = strict and math.isnan(x) and math.isnan(y)
            if not nan_in_strict and math.isfinite(stamp) and 0.0 <= stamp <= now + core.future_limit:
                assert core.rejection is not None and core.rejection.message.startswith('school/centroid')
        if rec is None:
            continue
        assert 0 <= rec.w_real < rec.num_cells and -1.0 <= rec.reward <= 1.0
        assert math.isfinite(rec.x_real) and math.isfinite(rec.y_real) and math.isfinite(rec.q_max)
        if rec.publish_action:
            assert 0.0 <= rec.x_target <= 1.0 and 0.0 <= rec.y_target <= 1.0  # on the display
        msg = to_message(rec)
        assert msg.mode in POLICIES
    assert np.all(np.isfinite(core.learner.q))


@pytest.mark.timeout(20)
def test_a_stamp_far_in_the_future_is_refused_not_enumerated():
    # found here: after the first step, a centroid stamped 1e9 s made on_centroid list a billion
    # missed boundaries (a hang, then the memory); it is now refused with a reason
    core = AgentCore(AgentConfig(mode='learned'), np.random.default_rng(0))
    rec, _ = core.on_centroid(0.5, 0.5, 1.0, 1.0)
    assert rec is not None
    rec, missed = core.on_centroid(0.5, 0.5, 1e9, 1.05)
    assert rec is None and missed == [] and core.rejection.kind == 'future'
    rec, _ = core.on_centroid(0.5, 0.5, 2.0, 2.0)
    assert rec is not None and rec.boundary == 2  # and the next good one is a step


@pytest.mark.timeout(20)
def test_a_jump_far_ahead_before_the_clock_runs_restarts_the_timing():
    # with sim time not started (now = 0) the future cannot be judged: a huge jump restarts the timing
    core = AgentCore(AgentConfig(mode='learned'), np.random.default_rng(0))
    assert core.on_centroid(0.5, 0.5, 1.0, 0.0)[0] is not None
    rec, missed = core.on_centroid(0.5, 0.5, 1e12, 0.0)
    assert rec is not None and missed == [] and core.clock_resets == 1


def test_nan_is_the_no_school_signal_in_strict_lockstep_and_a_warning_otherwise():
    strict = AgentCore(AgentConfig(mode='learned', strict_lockstep=True), np.random.default_rng(0))
    rec, missed = strict.on_centroid(math.nan, math.nan, 1.0, 1.0)
    assert rec is None and [m.boundary for m in missed] == [1] and strict.rejection is None
    paced = AgentCore(AgentConfig(mode='learned'), np.random.default_rng(0))
    rec, missed = paced.on_centroid(math.nan, math.nan, 1.0, 1.0)
    assert rec is None and missed == [] and 'NaN' in paced.rejection.message
    # an infinite centroid in strict lockstep is warned AND answers the boundary, so the clock moves on
    rec, missed = strict.on_centroid(math.inf, 0.5, 2.0, 2.0)
    assert rec is None and [m.boundary for m in missed] == [2] and strict.rejection.kind == 'infinite'


def test_unusable_virtual_inputs_keep_the_last_measurement():
    core = AgentCore(AgentConfig(mode='learned'), np.random.default_rng(0))
    core.on_virtual(0.3, 0.4, 1.0, 1.0)
    for x, y, t in [(math.inf, 0.4, 1.1), (9.0, 0.4, 1.1), (0.3, 0.4, 1e9)]:
        core.on_virtual(x, y, t, 1.1)
        assert core.rejection is not None and core._virtual == (0.3, 0.4, 1.0)
    core.on_virtual(math.nan, math.nan, 1.2, 1.2)  # NaN: no virtual fish shown (documented)
    assert core.rejection is None and core._virtual is None
