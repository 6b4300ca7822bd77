description: >-
  Simulated school seen through a simulated camera: fish_sim renders the camera's view (the display's
  headless frames warped through the calibration as the backlit background, the school as dark fish
  silhouettes, noise) at 640x540 on /camera/image_raw, and the real tracker measures /school/centroid
  from it. Slower than `sim` (pixels at every step): 5x real time.
# Camera-sized images between processes: Fast DDS with a large shared-memory segment (without it,
# best-effort frames of several MB go out as UDP fragments and many are lost).
env:
  FASTRTPS_DEFAULT_PROFILES_FILE: $FISHRIG_ROOT/config/dds/fastdds_large_images.xml

# Every node runs on the sim's /clock.
use_sim_time: true

# tools/graph --record DIR runs: tools/record --out DIR --use-sim-time <args>
record:
  args: []
  respawn: true
  required: true
  # restarted on Fast DDS over UDP alone (no shared memory): a process restarted on the shared-memory
  # port of a SIGKILLed one can be left deaf by Fast DDS 2.14; this one moves no images (remove the
  # line if you add --images to args: camera frames need shared memory)
  respawn_env: {FASTRTPS_DEFAULT_PROFILES_FILE: $FISHRIG_ROOT/config/dds/fastdds_udp.xml}

nodes:
  - name: fish_sim
    # supervision (as ros2 launch): a node that dies is restarted after respawn_delay s, at most
    # max_restarts times in restart_window s; it continues where it was (its state file / checkpoint)
    respawn: true
    respawn_delay: 0.5
    package: fish_sim
    executable: sim_node
    parameters:
      output: image
      publish_clock: true
      speedup: 5.0             # sim seconds per wall second (camera frames: 50 per wall second)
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
      publish_truth: true      # /sim/school_truth: centroid of the drawn real-fish pixels
      calibration: ''          # '' = $FISHRIG_ROOT/config/calibration.yaml (camera 640x540, display 1366x768)
      camera_width: 640
      camera_height: 540
      n_fish: 3
      fish_length: 0.12        # viewport widths, as the display's virtual fish
      school_spread: 0.06
      noise: 3.0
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
      output: headless         # frames on /display/image for the simulated camera
      frame_rate: 10.0         # sim Hz: one frame per camera frame
      inv_tau_virtual: 3.0     # as in sim.yaml (the MDP the warm start was trained on)
      num_cells: 10

  - name: fish_tracker
    respawn: true
    respawn_delay: 0.5
    package: fish_tracker
    executable: tracker_node
    parameters:
      # made by: tools/background --render-sim config/calibration.yaml --out config/sim/background.png
      #          tools/train_classifier --render-sim config/calibration.yaml \
      #              --background config/sim/background.png --max-per-class 800 --out-dir config/sim
      background_file: config/sim/background.png
      lut_file: config/sim/classifier_lut.npz
      calibration_file: config/calibration.yaml
      threshold: 40.0
      opening_iterations: 3    # the packaged sprite's black tail bars are ~6 px wide here;
      kernel_size: 5           # real fish ~16 px: a 3 x 5x5 opening keeps fish, drops bars

  - name: q_agent
    respawn: true
    respawn_delay: 0.5
    # restarted on Fast DDS over UDP alone (no shared memory; see record above): it moves no images
    respawn_env: {FASTRTPS_DEFAULT_PROFILES_FILE: $FISHRIG_ROOT/config/dds/fastdds_udp.xml}
    package: q_agent
    executable: agent_node
    parameters:              # owned by tools/protocol, which overrides them per phase
      mode: learned
