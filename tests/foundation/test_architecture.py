"""The layers hold: the core and the vision library never import rclpy, the core's public API is
annotated, every package's manifest declares what its code imports (rosdep keys as ROS expects them),
dependencies point one way (nodes -> fish_node, fish_vision -> fish_core; the console and the tools
on no node package), and each README's parameter table matches the node's own table."""

import ast
import importlib
import inspect
import pkgutil
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / 'ros_ws' / 'src'
PYTHON_PACKAGES = ('fish_core', 'fish_node', 'fish_vision', 'fish_camera', 'fish_tracker', 'q_agent',
                   'virtual_fish_display', 'fish_sim', 'fish_foxglove', 'fish_console')
# the pure packages: importing every module of them pulls in no ROS client library
PURE_PACKAGES = ('fish_core', 'fish_vision')
NODE_PACKAGES = ('fish_camera', 'fish_tracker', 'q_agent', 'virtual_fish_display', 'fish_sim',
                 'fish_foxglove')
# what a node package, the console and the tools may build on
FOUNDATION = {'fish_core', 'fish_node', 'fish_vision', 'fish_msgs'}
TOOLS = ROOT / 'tools' / 'fishrig_tools'
PROJECT = {p.name for p in SRC.iterdir() if (p / 'package.xml').is_file()}
# ROS packages a node may import, declared under their own name
ROS_PACKAGES = {'rclpy', 'rcl_interfaces', 'std_msgs', 'geometry_msgs', 'sensor_msgs', 'builtin_interfaces',
                'rosgraph_msgs', 'ament_index_python', 'diagnostic_msgs'}
# third-party modules -> their rosdep keys (checked against ros/rosdistro rosdep/python.yaml; the one
# key rosdistro lacks is defined in requirements/rosdep.yaml)
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'cv2': 'python3-opencv', 'yaml': 'python3-yaml',
               'sklearn': 'python3-sklearn', 'scipy': 'python3-scipy', 'numba': 'python3-numba',
               'gymnasium': 'python3-gymnasium-pip', 'pygame': 'python3-pygame',
               'rosbags': 'python3-rosbags-pip', 'foxglove': 'python3-foxglove-sdk-pip',
               'websockets': 'python3-websockets', 'gi': 'python3-gi', 'pypylon': 'python3-pypylon-pip',
               'starlette': 'python3-starlette-pip', 'uvicorn': 'python3-uvicorn-pip'}
LOCAL_ROSDEP = ROOT / 'requirements' / 'rosdep.yaml'


def _modules(package):
    root = SRC / package / package
    return sorted(p for p in root.rglob('*.py') if '__pycache__' not in p.parts)


def _imports(path):
    tree = ast.parse(path.read_text(), str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split('.')[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split('.')[0])
    return out


def _exec_depends(package):
    root = ET.parse(SRC / package / 'package.xml').getroot()
    return [(e.tag, (e.text or '').strip()) for e in root if e.tag in ('depend', 'exec_depend')]


@pytest.mark.parametrize('package', PURE_PACKAGES)
def test_pure_package_never_imports_rclpy(package):
    names = [package] + [f'{package}.{m.name}'
                         for m in pkgutil.iter_modules([str(SRC / package / package)])]
    code = ('import importlib, sys\n'
            f'for name in {names!r}: importlib.import_module(name)\n'
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py', "
            "'rcl_interfaces', 'fish_node')))")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == '[]', f'{package} pulled in ROS: {out.stdout}'
    assert len(names) > 8       # every module was imported (the listing is not empty by accident)


def test_core_public_api_is_annotated():
    missing = []
    for info in pkgutil.iter_modules([str(SRC / 'fish_core' / 'fish_core')]):
        mod = importlib.import_module(f'fish_core.{info.name}')
        for name, obj in vars(mod).items():
            if name.startswith('_') or getattr(obj, '__module__', None) != mod.__name__:
                continue
            funcs = []
            if inspect.isfunction(obj):
                funcs = [(name, obj)]
            elif inspect.isclass(obj):
                funcs = [(f'{name}.{m}', f) for m, f in vars(obj).items()
                         if inspect.isfunction(f) and (not m.startswith('_') or m == '__init__')]
            for qual, f in funcs:
                if getattr(f, '__wrapped__', None) is not None or type(f).__name__ == 'CPUDispatcher':
                    continue
                sig = inspect.signature(f)
                params = [p for p in sig.parameters.values() if p.name not in ('self', 'cls')
                          and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
                unannotated = [p.name for p in params if p.annotation is inspect.Parameter.empty]
                no_return = (sig.return_annotation is inspect.Signature.empty
                             and qual.split('.')[-1] != '__init__')
                if unannotated or no_return:
                    missing.append(f'{mod.__name__}.{qual}: '
                                   + ', '.join(unannotated + (['return'] if no_return else [])))
    assert not missing, 'public fish_core API without annotations:\n' + '\n'.join(missing)


@pytest.mark.parametrize('package', PYTHON_PACKAGES)
def test_manifest_declares_every_import(package):
    deps = _exec_depends(package)
    bad_elements = [text for _, text in deps if not text or re.search(r'\s', text)]
    assert not bad_elements, f'{package}/package.xml: one rosdep key per element, got {bad_elements}'
    declared = {text for _, text in deps}
    imported = set()
    for path in _modules(package):
        imported |= _imports(path)
    imported -= set(sys.stdlib_module_names) | {package, '__future__'}
    needed, unknown = set(), set()
    for name in imported:
        if name in PROJECT or name in ROS_PACKAGES:
            needed.add(name)
        elif name in ROSDEP_KEYS:
            needed.add(ROSDEP_KEYS[name])
        else:
            unknown.add(name)
    assert not unknown, f'{package} imports {sorted(unknown)}: add their rosdep keys to ROSDEP_KEYS'
    assert not needed - declared, f'{package}/package.xml lacks {sorted(needed - declared)}'
    stale = {d for d in declared if d in PROJECT} - needed
    assert not stale, f'{package}/package.xml declares project packages it never imports: {sorted(stale)}'


def test_keys_missing_upstream_are_defined_locally():
    import yaml
    local = set(yaml.safe_load(LOCAL_ROSDEP.read_text()))
    assert {'python3-foxglove-sdk-pip', 'gir1.2-aravis', 'python3-starlette-pip',
            'python3-uvicorn-pip'} <= local


def test_dependencies_point_one_way():
    deps = {p: {t for _, t in _exec_depends(p)} & PROJECT for p in PYTHON_PACKAGES}
    assert deps['fish_core'] == set(), 'the core depends on no other project package'
    assert deps['fish_node'] <= {'fish_core'}
    assert deps['fish_vision'] <= {'fish_core'}, 'the vision library builds on the core only'
    for pkg in NODE_PACKAGES + ('fish_console',):
        assert deps[pkg] <= FOUNDATION, f'{pkg} depends on a node package: {sorted(deps[pkg] - FOUNDATION)}'
        assert 'fish_node' in deps[pkg], f'{pkg} is not built on the node skeleton'
    # the console sits above the loop's nodes, as the tools do: it runs the vision library's set-up
    # code (background median, classifier training, ArUco) and watches the rest over ROS
    assert not [p for p in PYTHON_PACKAGES if 'fish_console' in deps[p]]


def test_tools_import_no_node_package():
    # the tools talk to nodes over ROS and share code through the foundation packages only
    node_packages = set(NODE_PACKAGES) | {'fish_console'}
    found = []
    for path in sorted(TOOLS.glob('*.py')):
        for name in sorted(_imports(path) & node_packages):
            found.append(f'{path.relative_to(ROOT)} imports {name}')
    assert not found, '\n'.join(found)
    assert len(list(TOOLS.glob('*.py'))) > 20   # the glob found the tools


README_TABLES = {
    'q_agent': ['q_agent.agent_node'],
    'fish_sim': ['fish_sim.sim_node', 'fish_sim.image_output'],
    'virtual_fish_display': ['virtual_fish_display.display_node'],
    'fish_tracker': ['fish_tracker.tracker_node'],
    'fish_camera': ['fish_camera.camera_node'],
    'fish_foxglove': ['fish_foxglove.foxglove_node'],
    'fish_console': ['fish_console.console_node'],
}


@pytest.mark.parametrize('package', sorted(README_TABLES))
def test_readme_parameter_table_matches_the_node(package):
    table = [p for m in README_TABLES[package] for p in importlib.import_module(m).PARAMETERS]
    rows = {}
    for line in (SRC / package / 'README.md').read_text().splitlines():
        m = re.match(r'\|\s*`([a-z_0-9]+)`\s*\|([^|]*)\|([^|]*)\|([^|]*)\|', line)
        if m and len(line.strip('|').split('|')) >= 5:
            rows[m.group(1)] = (m.group(2).strip().strip('`'), m.group(4).strip())
    rows.pop('use_sim_time', None)
    from fish_node.parameters import readme_rows
    hint = 'regenerate with: python -m fish_node ' + ' '.join(README_TABLES[package]) + '\n' + '\n'.join(
        r for m in README_TABLES[package] for r in readme_rows(m))
    assert set(rows) == {p.name for p in table}, hint
    for p in table:
        assert rows[p.name] == (p.default_text(), p.range_text()), f'{p.name}: README {rows[p.name]}\n{hint}'


def test_architecture_doc_draws_the_dependencies_the_manifests_declare():
    text = (ROOT / 'docs' / 'architecture.md').read_text()
    block = text.split('<!-- dependencies:begin -->')[1].split('<!-- dependencies:end -->')[0]
    drawn = {}
    for line in block.splitlines():
        if '->' in line:
            pkg, _, deps = (s.strip() for s in line.partition('->'))
            drawn[pkg] = set() if deps.startswith('(') else {d.strip() for d in deps.split(',')}
    actual = {p: {t for _, t in _exec_depends(p)} & PROJECT for p in PROJECT}
    assert drawn == actual


def test_model_api_reference_is_generated_from_the_current_core():
    from fishrig_tools import model_api
    assert model_api.DOC.read_text() == model_api.render(), \
        'docs/model-api.md is not current: run python -m fishrig_tools.model_api'
