"""Every package's executable starts with `ros2 run PKG EXE --ros-args -p name:=value`, applies the
parameter (read back over the node's real get_parameters service) and exits cleanly on Ctrl-C."""

import signal

import cv2
import numpy as np
import pytest
from helpers.graph import call_service, spin_until
from rcl_interfaces.srv import GetParameters


def _camera_folder(tmp_path):
    folder = tmp_path / 'frames'
    folder.mkdir()
    cv2.imwrite(str(folder / 'f0.png'), np.full((48, 64, 3), 200, np.uint8))
    return str(folder)


def _background(tmp_path):
    path = tmp_path / 'background.png'
    cv2.imwrite(str(path), np.full((48, 64, 3), 200, np.uint8))
    return str(path)


FILES = {'<folder>': _camera_folder, '<background>': _background}


CASES = [
    # package, executable, node name, {param: value}, expected read-back
    ('q_agent', 'agent_node', 'q_agent', {'step_period': 2.5}, {'step_period': 2.5}),
    ('fish_sim', 'sim_node', 'fish_sim', {'rate': 5.0}, {'rate': 5.0}),
    ('virtual_fish_display', 'display_node', 'virtual_fish_display',
     {'output': 'none', 'frame_rate': 12.0}, {'frame_rate': 12.0}),
    ('fish_tracker', 'tracker_node', 'fish_tracker', {'background_file': '<background>', 'threshold': 33.0},
     {'threshold': 33.0}),
    ('fish_camera', 'camera_node', 'fish_camera', {'source': '<folder>', 'loop': True, 'fps': 4.0},
     {'fps': 4.0}),   # looping: a one-frame folder must not end the node before the check
]


def _value(parameter_value):
    # rcl_interfaces/ParameterValue: type 2 = integer, 3 = double, 4 = string, 1 = bool
    return {1: parameter_value.bool_value, 2: parameter_value.integer_value,
            3: parameter_value.double_value, 4: parameter_value.string_value}.get(parameter_value.type)


@pytest.mark.parametrize('package,executable,node_name,params,expected', CASES,
                         ids=[c[0] for c in CASES])
def test_executable_applies_parameter_and_stops_on_ctrl_c(package, executable, node_name, params, expected,
                                                          processes, rclpy_node, tmp_path):
    params = {k: (FILES[v](tmp_path) if v in FILES else v) for k, v in params.items()}
    proc = processes.ros2_run(package, executable, params=params)
    client = rclpy_node.create_client(GetParameters, f'/{node_name}/get_parameters')
    assert spin_until(rclpy_node, lambda: client.service_is_ready() or proc.proc.poll() is not None,
                      timeout=30)
    assert client.service_is_ready(), f'{package}/{executable} never offered its services:\n{proc.output}'
    response = call_service(rclpy_node, client, GetParameters.Request(names=list(expected)))
    assert response is not None, f'get_parameters did not answer:\n{proc.output}'
    values = [_value(v) for v in response.values]
    assert dict(zip(expected, values)) == expected
    assert proc.proc.poll() is None, f'{package}/{executable} exited early:\n{proc.output}'
    code = proc.stop(signal.SIGINT, timeout=15)
    assert code == 0, f'exit code {code} after SIGINT:\n{proc.output}'
    assert 'Traceback' not in proc.output, proc.output


BAD = [
    # package, executable, {param: bad value}, text the one error line must hold
    ('q_agent', 'agent_node', {'gamma': 1.5}, 'gamma'),
    ('fish_sim', 'sim_node', {'rate': -5.0}, 'bad parameter rate'),
    ('virtual_fish_display', 'display_node', {'output': 'none', 'frame_rate': -1.0},
     'bad parameter frame_rate'),
    ('fish_tracker', 'tracker_node', {'background_file': '<background>', 'threshold': -3.0},
     'bad parameter threshold'),
    ('fish_camera', 'camera_node', {'source': '<folder>', 'fps': 'fast'}, 'bad parameter fps'),
]


@pytest.mark.parametrize('package,executable,params,needle', BAD, ids=[c[0] for c in BAD])
def test_executable_refuses_a_bad_parameter_with_one_line_and_exit_2(package, executable, params, needle,
                                                                     processes, tmp_path):
    # the same contract for every node: a value outside its descriptor's range (or of the wrong
    # type) ends it at start-up with exit code 2 and an error naming the parameter, no traceback
    params = {k: (FILES[v](tmp_path) if v in FILES else v) for k, v in params.items()}
    proc = processes.ros2_run(package, executable, params=params)
    code = proc.proc.wait(30)
    proc.stop()
    assert code == 2, f'exit code {code}:\n{proc.output}'
    assert needle in proc.output and 'Traceback' not in proc.output, proc.output
