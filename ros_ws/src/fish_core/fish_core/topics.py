"""The graph's topic and service names: the contract between the nodes (docs/graph.md, "The topic contract").

Names are RELATIVE, so a whole graph runs under a namespace (``/tank1/agent/step``) and several tanks
share one ROS domain or one DDS network; ``resolve(name, namespace)`` gives the absolute name.
``/clock`` is the one absolute name (ROS time sources subscribe to it); a namespaced simulated graph
remaps it to ``<namespace>/clock`` (see ``clock_topic``), so each tank keeps its own sim time.
"""

from __future__ import annotations

CAMERA_IMAGE = 'camera/image_raw'          # sensor_msgs/Image, bgr8, sensor-data QoS
SCHOOL_CENTROID = 'school/centroid'        # geometry_msgs/PointStamped, viewport coordinates
SCHOOL_SPREAD = 'school/spread'            # geometry_msgs/Vector3Stamped, (var_x, var_y, cov_xy) viewport^2
VIRTUAL_CENTROID = 'virtual/centroid'      # geometry_msgs/PointStamped, the virtual group's position
AGENT_ACTION = 'agent/action'              # std_msgs/Int8, absolute cell displacement (+ = right)
AGENT_REWARD = 'agent/reward'              # std_msgs/Float32, r_n of the paper
AGENT_STEP = 'agent/step'                  # fish_msgs/msg/AgentStep, one record per step
AGENT_POLICY = 'agent/policy'              # std_msgs/Float32MultiArray, policy:=ppo: its action probabilities
VIRTUAL_MOTION = 'virtual/motion'          # fish_msgs/msg/VirtualMotion, the virtual group's lag law
DISPLAY_IMAGE = 'display/image'            # sensor_msgs/Image, the display's frame (headless mode)
DISPLAY_CALIBRATION_PATTERN = 'display/calibration_pattern'   # std_msgs/String (JSON), the markers shown
LOCKSTEP_DONE = 'lockstep/done'            # fish_msgs/msg/LockstepDone, strict lockstep handshake
TRACKER_DEBUG_IMAGE = 'tracker/debug_image'
SIM_SCHOOL_TRUTH = 'sim/school_truth'      # geometry_msgs/PointStamped, simulation ground truth
RUN_INFO = 'fishrig/run_info'              # std_msgs/String (JSON), written by tools/record
EVENTS = 'fishrig/events'                  # std_msgs/String (JSON), supervision: deaths and restarts
PROTOCOL_STATUS = 'protocol/status'        # std_msgs/String (JSON), published by tools/protocol
CLOCK = '/clock'                           # rosgraph_msgs/Clock (absolute; see clock_topic)

AGENT_NODE = 'q_agent'
SET_MODE_SERVICE = f'{AGENT_NODE}/set_mode'   # fish_msgs/srv/SetMode, the agent's private ~/set_mode

#: topic -> message type of the topics a protocol run records (the closed loop, no images)
LOOP_TOPICS = {
    AGENT_STEP: 'fish_msgs/msg/AgentStep',
    AGENT_ACTION: 'std_msgs/msg/Int8',
    AGENT_REWARD: 'std_msgs/msg/Float32',
    SCHOOL_CENTROID: 'geometry_msgs/msg/PointStamped',
    VIRTUAL_CENTROID: 'geometry_msgs/msg/PointStamped',
}


def normalize_namespace(namespace: str | None) -> str:
    """'' / None / '/' -> ''; 'tank1' or '/tank1/' -> '/tank1'. Raises ValueError on a bad name."""
    ns = (namespace or '').strip().strip('/')
    if not ns:
        return ''
    for part in ns.split('/'):
        if not part or not (part[0].isalpha() or part[0] == '_') or not all(
                c.isalnum() or c == '_' for c in part):
            raise ValueError(f'namespace {namespace!r}: each part must start with a letter or _ and hold '
                             'only letters, digits and _')
    return '/' + ns


def resolve(name: str, namespace: str | None = '') -> str:
    """Absolute name of topic ``name`` in ``namespace`` (absolute names are returned unchanged)."""
    if name.startswith('/'):
        return name
    return f'{normalize_namespace(namespace)}/{name}'


def clock_topic(namespace: str | None = '') -> str:
    """The clock of a (simulated) graph: /clock, or <namespace>/clock under a namespace."""
    ns = normalize_namespace(namespace)
    return f'{ns}/clock' if ns else CLOCK


def split_namespace(topic: str, relative: str) -> str | None:
    """The namespace of absolute ``topic`` if it is ``relative`` under some namespace, else None:
    ('/tank1/agent/step', 'agent/step') -> '/tank1'; ('/agent/step', 'agent/step') -> ''."""
    suffix = '/' + relative
    if topic == suffix:
        return ''
    if topic.endswith(suffix) and topic.startswith('/'):
        return topic[:-len(suffix)]
    return None
