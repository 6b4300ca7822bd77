# The golden run: a short strict-lockstep protocol with a fixed seed whose every agent/step is compared
# with golden_steps.csv (tests/golden/test_golden_run.py). A change of behaviour shows up there as the
# first step that differs. Regenerate after an intended change:
#   scripts/with-env python tests/golden/golden.py --update
name: golden
description: A few hundred steps of every mode the paper's protocol uses, target switched every 20 steps.
switch_every: 20
warm_start:
  p_ignore: 0.6
  steps: 20000
  switch_every: protocol
phases:
  - {name: train, mode: train, steps: 120}
  - {name: learned, mode: learned, steps: 60, rest: 10}
  - {name: stay_at_edge, mode: stay_at_edge, steps: 40, rest: 10}
  - {name: no_stimulus, mode: no_stimulus, steps: 40, rest: 10}
