name: golden-image
description: The sim-image golden run's protocol (camera render and real tracker in the loop), short for the suite's time; target switched every 10 steps.
switch_every: 10
warm_start:
  p_ignore: 0.6
  steps: 20000
  switch_every: protocol
phases:
  - {name: train, mode: train, steps: 30}
  - {name: learned, mode: learned, steps: 20, rest: 4}
  - {name: stay_at_edge, mode: stay_at_edge, steps: 10, rest: 4}
  - {name: no_stimulus, mode: no_stimulus, steps: 10, rest: 4}
