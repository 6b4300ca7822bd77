description: >-
  Simulated school in the loop, centroid only (no camera, no tracker, no pixels): fish_sim is the
  clock (strict lockstep: as fast as the loop answers, the same run for the same seed), the display
  moves the virtual group without drawing it, the agent acts.
# A process the supervisor restarts runs Fast DDS over UDP on 127.0.0.1 alone, without shared memory:
# Fast DDS 2.14 can leave a process restarted on the shared-memory port of a SIGKILLed one deaf (it
# re-creates the port while the others keep writing into the old one). A UDP port has no such
# state. The first start keeps shared memory, as every other process (README.md, "Network exposure").
respawn_env:
  FASTRTPS_DEFAULT_PROFILES_FILE: $FISHRIG_ROOT/config/dds/fastdds_udp.xml

# Every node runs on the sim's /clock.
use_sim_time: true

# tools/graph --record DIR runs: tools/record --out DIR --use-sim-time <args>
record:
  args: []
  respawn: true       # a restarted recorder continues into a new file of the same bag
  required: true      # its loss for good ends the run: no data would be recorded

nodes:
  - name: fish_sim
    # supervision (as ros2 launch): a node that dies is restarted after respawn_delay s, at most
    # max_restarts times in restart_window s; it continues where it was (its state file / checkpoint)
    respawn: true
    respawn_delay: 0.5
    package: fish_sim
    executable: sim_node
    parameters:
      output: centroid
      publish_clock: true
      # max: strict lockstep. No wall-clock pacing: the clock moves to the next step boundary when the
      # display has answered the agent's step, so the graph runs as fast as its slowest process and
      # a seed gives the same run on any machine and load. A number (25.0) paces the clock at that
      # many sim seconds per wall second instead (models delays and jitter; see fish_sim's README),
      # with the lockstep back-pressure below.
      speedup: max
      rate: 10.0               # Hz: the camera's frame rate (paper 2.4)
      seed: 0
      # s (sim): an older /virtual/centroid = no virtual fish. 2 s, not the node default 0.5: at 25x
      # a display hiccup of 20 ms wall already ages its 10 Hz messages by 0.5 sim-s, and the school
      # then ignored fish that were on screen (graph-trained Q tables degraded; 3 runs at 3 s were
      # as good as offline training). no_stimulus is unaffected: its phases follow a 120-step rest.
      virtual_timeout: 2.0
      # hold sim time at each step boundary until the agent's /agent/step for it arrives (wall
      # timeout 0.5 s): a slow or loaded machine then runs the graph slower instead of missing steps
      lockstep: true
      lockstep_step_period: 1.0   # = q_agent step_period (tools/protocol keeps them equal)
      # paper Table 2 (simulation study); the rig protocol in simulation uses p = 0.6
      dt_max: 3.0
      theta: 0.3
      p_ignore: 0.6
      dx_max: 0.2
      dy_max: 0.2
      inv_tau_real: 1.0

  - name: virtual_fish_display
    respawn: true
    respawn_delay: 0.5
    package: virtual_fish_display
    executable: display_node
    parameters:
      output: none             # nobody looks at pixels here: /virtual/centroid only
      frame_rate: 10.0         # sim Hz: one frame per sim tick
      # 1/tau_virtual = 3 1/s as in the simulation study (Table 1) that the protocol warm-starts
      # from, so the graph is the same MDP as the offline trainer; the rig's Table 3 value is 1 1/s
      # (the display's default): --set virtual_fish_display.inv_tau_virtual=1.0
      inv_tau_virtual: 3.0
      num_cells: 10

  - name: q_agent
    respawn: true
    respawn_delay: 0.5
    package: q_agent
    executable: agent_node
    parameters:              # owned by tools/protocol, which overrides them per phase
      mode: learned
