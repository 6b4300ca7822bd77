"""Hostile-input tests: hypothesis settings shared by the property tests of this folder.

deadline=None: the machine is shared and loaded, a slow example is not a failure. In CI (CI=true)
the examples are derandomized, so a CI run is reproducible; locally every run draws new ones (and
hypothesis' example database in .hypothesis/ replays any failure found before)."""

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    'fishrig',
    deadline=None,
    max_examples=100,
    derandomize=bool(os.environ.get('CI')),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.load_profile(os.environ.get('FISHRIG_HYPOTHESIS_PROFILE', 'fishrig'))
