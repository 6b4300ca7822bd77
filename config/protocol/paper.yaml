# The paper's rig protocol (Nishii & Kawashima, section 5.2), as data for tools/protocol.
# Copy this file to write your own and run it with: tools/protocol --protocol my.yaml
name: paper
description: >-
  Warm start from the offline trainer (p = 0.6, N = 1e6), train 1800 steps against the fish, then 900
  steps each of the learned policy, stay-at-edge and no stimulus, each after a rest without stimulus.

# K: the target direction flips every K steps within a phase (paper: "at intervals"; 60 steps = 1 min
# at the rig). Every phase starts guiding right (direction: 1). 0 = hold the direction.
switch_every: 60

# The offline-trained Q table the training starts from (section 5.2: p = 0.6, N = 1e6). switch_every:
# 'protocol' trains it on this protocol's own task (target flipped every K steps); 0 = one way only,
# the paper study's table (tools/sim_study). Omit the whole block to start from Q = 0.
warm_start:
  p_ignore: 0.6
  steps: 1000000
  switch_every: protocol

# name: bag folder and analysis condition; mode: the agent's policy; steps: agent steps (1 s each at
# the rig); rest: steps of no stimulus before the phase (paper: >= 10 min; not recorded);
# recorded: one bag holding exactly the phase's steps (default true).
phases:
  - {name: train, mode: train, steps: 1800}
  - {name: learned, mode: learned, steps: 900, rest: 120}
  - {name: stay_at_edge, mode: stay_at_edge, steps: 900, rest: 120}
  - {name: no_stimulus, mode: no_stimulus, steps: 900, rest: 120}
