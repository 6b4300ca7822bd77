"""Unit tests of the minimal `ros2 run` (scripts/ros2): ament-index resolution and argument pass-through."""

import importlib.machinery
import importlib.util
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHIM = ROOT / 'scripts' / 'ros2'


def load_shim():
    loader = importlib.machinery.SourceFileLoader('ros2_shim', str(SHIM))
    spec = importlib.util.spec_from_loader('ros2_shim', loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


ros2 = load_shim()


def make_prefix(tmp_path, name, package, executables=(), marker=True):
    """A fake install prefix with an ament index marker and lib/<package>/<exe> files."""
    prefix = tmp_path / name
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    if marker:
        (index / package).write_text('')
    lib = prefix / 'lib' / package
    lib.mkdir(parents=True)
    for exe, executable in executables:
        path = lib / exe
        path.write_text('#!/bin/sh\necho "$0" "$@"\n')
        if executable:
            path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return prefix


def test_resolves_executable_from_first_prefix_holding_the_package(tmp_path, monkeypatch):
    first = make_prefix(tmp_path, 'a', 'other', [('x', True)])
    second = make_prefix(tmp_path, 'b', 'demo', [('talker', True)])
    third = make_prefix(tmp_path, 'c', 'demo', [('talker', True)])
    monkeypatch.setenv('AMENT_PREFIX_PATH', os.pathsep.join(map(str, [first, second, third])))
    assert ros2.executable_path('demo', 'talker') == str(second / 'lib' / 'demo' / 'talker')


def test_unknown_package_and_missing_or_non_executable_file(tmp_path, monkeypatch):
    prefix = make_prefix(tmp_path, 'a', 'demo', [('talker', True), ('notes.txt', False)])
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    with pytest.raises(ros2.RunError, match="Package 'nope' not found"):
        ros2.executable_path('nope', 'talker')
    with pytest.raises(ros2.RunError, match='No executable found.*talker'):
        ros2.executable_path('demo', 'listener')
    with pytest.raises(ros2.RunError, match='No executable found'):
        ros2.executable_path('demo', 'notes.txt')


def test_lib_dir_without_index_marker_is_not_a_package(tmp_path, monkeypatch):
    prefix = make_prefix(tmp_path, 'a', 'demo', [('talker', True)], marker=False)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    with pytest.raises(ros2.RunError, match='not found'):
        ros2.executable_path('demo', 'talker')


def test_parse_run_passes_ros_args_through_untouched():
    prefix, pkg, exe, rest = ros2.parse_run(
        ['demo', 'talker', 'positional', '--ros-args', '-p', 'rate:=2.5', '-r', '__node:=t2'])
    assert (prefix, pkg, exe) == ([], 'demo', 'talker')
    assert rest == ['positional', '--ros-args', '-p', 'rate:=2.5', '-r', '__node:=t2']


@pytest.mark.parametrize('argv', [['--prefix', 'valgrind --tool=memcheck', 'demo', 'talker'],
                                  ['--prefix=valgrind --tool=memcheck', 'demo', 'talker']])
def test_parse_run_prefix_forms(argv):
    prefix, pkg, exe, rest = ros2.parse_run(argv)
    assert prefix == ['valgrind', '--tool=memcheck'] and (pkg, exe, rest) == ('demo', 'talker', [])


@pytest.mark.parametrize('argv', [[], ['demo'], ['--prefix'], ['-h']])
def test_parse_run_incomplete_requests_give_usage(argv):
    with pytest.raises(ros2.RunError, match='usage: ros2 run'):
        ros2.parse_run(argv)


def run_shim(*args, env=None):
    return subprocess.run([sys.executable, str(SHIM), *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=30)


def test_cli_execs_the_executable_with_its_arguments(tmp_path):
    prefix = make_prefix(tmp_path, 'a', 'demo', [('talker', True)])
    result = run_shim('run', 'demo', 'talker', '--ros-args', '-p', 'x:=1',
                      env={'AMENT_PREFIX_PATH': str(prefix)})
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == [str(prefix / 'lib/demo/talker'), '--ros-args', '-p', 'x:=1']


def test_cli_exit_code_is_the_executables(tmp_path):
    prefix = make_prefix(tmp_path, 'a', 'demo', [])
    failing = prefix / 'lib' / 'demo' / 'fails'
    failing.write_text('#!/bin/sh\nexit 7\n')
    failing.chmod(0o755)
    assert run_shim('run', 'demo', 'fails', env={'AMENT_PREFIX_PATH': str(prefix)}).returncode == 7


@pytest.mark.parametrize('verb', ['topic', 'bag', 'launch', 'frobnicate'])
def test_cli_other_verbs_answer_clearly_with_exit_2(verb):
    result = run_shim(verb, 'list')
    assert result.returncode == 2
    assert f"'{verb}'" in result.stderr and "only implements 'ros2 run'" in result.stderr


def test_cli_unknown_package_exits_1_with_message(tmp_path):
    result = run_shim('run', 'nope', 'x', env={'AMENT_PREFIX_PATH': str(tmp_path)})
    assert result.returncode == 1 and "Package 'nope' not found" in result.stderr


def test_environment_resolves_every_project_package():
    """In the set-up environment, each package's executable resolves through the real ament index."""
    expected = {'fish_camera': 'camera_node', 'fish_tracker': 'tracker_node',
                'virtual_fish_display': 'display_node', 'q_agent': 'agent_node',
                'fish_sim': 'sim_node', 'fish_msgs': 'msg_tool'}
    for package, executable in expected.items():
        path = Path(ros2.executable_path(package, executable))
        assert path.parent.name == package and os.access(path, os.X_OK)
