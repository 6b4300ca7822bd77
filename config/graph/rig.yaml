description: >-
  The real rig: camera (V4L2/UVC) -> tracker -> agent -> display window behind the tank, on the
  wall clock. On a rig not set up yet the tracker waits (no centroids) until its background,
  classifier and calibration exist: make them in the console's Set-up tab (--console) or with
  tools/background, tools/train_classifier and tools/calibrate while the graph runs.
# Camera-sized images between processes: Fast DDS with a large shared-memory segment (without it,
# best-effort frames of several MB go out as UDP fragments and many are lost).
env:
  FASTRTPS_DEFAULT_PROFILES_FILE: $FISHRIG_ROOT/config/dds/fastdds_large_images.xml

use_sim_time: false

record:
  args: []
  respawn: true
  required: true      # at the rig a run without its recording is no run
  # restarted on Fast DDS over UDP alone (no shared memory): a process restarted on the shared-memory
  # port of a SIGKILLed one can be left deaf by Fast DDS 2.14; this one moves no images (remove the
  # line if you add --images to args: camera frames need shared memory)
  respawn_env: {FASTRTPS_DEFAULT_PROFILES_FILE: $FISHRIG_ROOT/config/dds/fastdds_udp.xml}

nodes:
  - name: fish_camera
    # supervision (as ros2 launch): a node that dies is restarted after respawn_delay s, at most
    # max_restarts times in restart_window s; it continues where it was (its state file / checkpoint)
    respawn: true
    respawn_delay: 1.0
    package: fish_camera
    executable: camera_node
    parameters:
      source: /dev/video0
      fps: 10.0                # paper 2.3: 10 fps
      width: 1280              # paper's FLIR Flea3: 1280x1080 (refused settings are logged)
      height: 1080
      frame_id: camera

  - name: fish_tracker
    respawn: true
    respawn_delay: 1.0
    package: fish_tracker
    executable: tracker_node
    parameters:
      background_file: config/rig/background.png
      lut_file: config/rig/classifier_lut.npz
      calibration_file: config/calibration.yaml
      # a missing file = a rig not set up yet: run without tracking, say what is missing and how to
      # make it, track once it is there (a bad file still ends the tracker: exit 2, not respawned)
      wait_for_files: true
      threshold: 40.0
      opening_iterations: 2
      kernel_size: 3

  - name: virtual_fish_display
    respawn: true
    respawn_delay: 1.0
    package: virtual_fish_display
    executable: display_node
    parameters:
      output: window           # full screen on the display behind the tank
      frame_rate: 30.0
      num_cells: 10

  - name: q_agent
    respawn: true
    respawn_delay: 1.0
    # restarted on Fast DDS over UDP alone (no shared memory; see record above): it moves no images
    respawn_env: {FASTRTPS_DEFAULT_PROFILES_FILE: $FISHRIG_ROOT/config/dds/fastdds_udp.xml}
    package: q_agent
    executable: agent_node
    parameters:
      mode: learned
