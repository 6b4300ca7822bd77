"""fish_sim's individual-based school without ROS: the school interface (schools.py) behind SimCore,
strict lockstep's exact virtual law, the state a respawned sim reads, the camera's view of the fish."""

import json

import numpy as np
import pytest

from fish_core.atomic import PAGE_SIZE
from fish_core.calibration import load_calibration
from fish_core.fast import FastRNG
from fish_core.ibm import IBMParams
from fish_core.ibm_fast import FastIBM
from fish_core.params import ParameterError, SchoolParams
from fish_core.paths import default_calibration_path
from fish_core.virtual import LagMotion
from fish_sim.core import SimCore, StrictLockstep
from fish_sim.schools import IBMSchool
from fish_vision.camera_view import CameraView


def ibm_core(seed=3, n_fish=5, **kw):
    return SimCore(SchoolParams(), 10.0, seed, school_model='ibm', ibm=IBMParams(n_fish=n_fish, **kw))


def run(core, n, virtual):
    return [(core.tick(virtual), core.position) for _ in range(n)]


def test_seeded_reproducible_moving_and_inside_the_viewport():
    a, b, c = (run(ibm_core(s), 200, (0.3, 0.5)) for s in (3, 3, 4))
    assert a == b and a != c
    assert all(0.0 <= x <= 1.0 and 0.0 <= y <= 1.0 for _, (x, y) in a)
    assert len({p for _, p in a}) > 150


def test_the_school_is_the_trainers_compiled_school_fed_the_same_virtual_group():
    # strict lockstep: the start state is observed at the first boundary (1 s), so the law's absolute
    # times are shifted onto the school's clock; the trainer's FastIBM fed the law on its own clock
    # gives the very same measurements
    law = LagMotion(1.0, 0.5, 0.5, 0.8, 0.4, 3.0, True)
    core = ibm_core()
    strict = StrictLockstep(core, 1.0)
    strict.on_motion(LagMotion(0.0, 0.5, 0.5, 0.5, 0.5, 3.0, True))
    assert strict.next_ticks() == [(1.0, False)]
    strict.on_motion(law)
    got = []
    for _ in strict.next_ticks():
        core.tick(strict.tick_motion())
        got.append(core.position)
    seeded = FastRNG.from_seed(3)
    alone = FastIBM(IBMParams(n_fish=5), rng=FastRNG(np.empty(16), np.array([16, 0]), seeded.state))
    on_own_clock = LagMotion(0.0, 0.5, 0.5, 0.8, 0.4, 3.0, True)
    want = [alone.advance(alone.clock + 0.1, on_own_clock)[:2] for _ in range(10)]
    assert np.array(got) == pytest.approx(np.array(want), abs=1e-12)


def test_state_survives_json_fits_one_page_and_continues_the_same_run():
    for n_fish in (1, 5, 8):
        core = ibm_core(7, n_fish)
        run(core, 35, (0.6, 0.5))
        text = json.dumps(core.state())
        assert len(text.encode()) <= PAGE_SIZE     # rewrite_small's one write, not a rename
        again = ibm_core(7, n_fish)
        again.restore(json.loads(text))
        assert again.time == core.time
        assert run(again, 40, (0.4, 0.6)) == run(core, 40, (0.4, 0.6))


def test_a_state_of_another_school_is_refused_naming_it():
    ibm = ibm_core()
    centroid = SimCore(SchoolParams(), 10.0, 3)
    with pytest.raises(ParameterError, match='centroid school'):
        ibm.restore(json.loads(json.dumps(centroid.state())))
    with pytest.raises(ParameterError, match='ibm school'):
        centroid.restore(json.loads(json.dumps(ibm.state())))
    with pytest.raises(ParameterError, match='n_fish'):
        ibm_core(n_fish=4).restore(json.loads(json.dumps(ibm.state())))


@pytest.mark.parametrize('key, value', [
    ('rng_state', [-1, 2, 3, 4]), ('rng_state', [1, 2, 3]), ('rng_state', [2 ** 70, 1, 2, 3]),
    ('rng_buf', []), ('rng_ctl', [99, 0]), ('fish', 'abc'), ('fish', [[1, 2]]), ('counts', None),
    ('virtual_x', 'a'), ('heading', None), ('position', [1]), ('sim', [float('nan')] * 9),
])
def test_a_corrupt_state_is_refused_with_the_error_the_node_reports(key, value):
    # sim_node turns ParameterError into 'bad parameter state_file: ...' and exit 2; anything else
    # would be a traceback, and a bad buffer index a compiled loop reading past its array
    core = ibm_core(n_fish=2)
    state = json.loads(json.dumps(core.state()))
    state[key] = value
    with pytest.raises(ParameterError):
        ibm_core(n_fish=2).restore(state)


def test_held_points_face_the_group_the_way_it_last_moved():
    school = IBMSchool(IBMParams(n_fish=2), 0)
    for x in (0.5, 0.6, 0.6):
        school.advance(0.1, (x, 0.5))
    assert school.heading == 1.0
    school.advance(0.1, (0.4, 0.5))
    assert school.heading == -1.0


def test_the_cameras_view_of_the_fish_has_the_schools_measured_centroid():
    cal = load_calibration(default_calibration_path())
    core = ibm_core(5, 8)
    view = CameraView(cal, n_fish=8, noise=0.0, seed=1)
    errs = []
    for _ in range(30):
        run(core, 5, (0.5, 0.5))
        _, truth = view.render(None, None, fish=core.model.fish())
        errs.append(np.hypot(truth[0] - core.position[0], truth[1] - core.position[1]))
    # the model's raster is 0.25 cm (122 x 50 for the tank), the camera's 640 x 540
    assert max(errs) < 0.01


def test_the_ibm_school_has_the_measured_spread_the_centroid_model_none():
    core = ibm_core()
    run(core, 5, (0.3, 0.5))
    assert core.model.spread() == core.model.sim.measured[2:5]
    var_x, var_y, cov = core.model.spread()
    assert var_x > 0 and var_y > 0 and cov * cov <= var_x * var_y
    assert SimCore(SchoolParams(), 10.0, 3).model.spread() is None
