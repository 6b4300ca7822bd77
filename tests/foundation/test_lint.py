"""Lint and types as tests (as ros2/examples' test_pep8/test_mypy): ruff over every Python file of the
repository with the rules in pyproject.toml, and mypy over the pure core (fish_core)."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _tool(name):
    exe = shutil.which(name) or str(Path(sys.executable).parent / name)
    assert Path(exe).exists(), f'{name} is not installed in the project environment (scripts/setup)'
    return exe


def test_ruff_finds_nothing():
    out = subprocess.run([_tool('ruff'), 'check', '--no-cache', '--output-format', 'concise', '.'],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


def test_no_orphan_noqa_pragmas():
    # a noqa that silences nothing is noise (RUF100 finds those for the rules in force)
    out = subprocess.run([_tool('ruff'), 'check', '--no-cache', '--output-format', 'concise',
                          '--extend-select', 'RUF100', '.'],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


def test_mypy_on_the_core():
    # incremental, its cache under runs/ (ignored by git): 12 s from nothing, about 2 s once cached, which
    # keeps the quick loop (scripts/test -m "not graph") under a minute
    out = subprocess.run([_tool('mypy'), '--cache-dir', str(ROOT / 'runs' / 'cache' / 'mypy')], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr


def test_no_deprecated_logger_warn():
    hits = [f'{p.relative_to(ROOT)}:{i}' for p in ROOT.glob('ros_ws/src/*/*/*.py')
            for i, line in enumerate(p.read_text().splitlines(), 1) if 'get_logger().warn(' in line]
    assert not hits, f'rclpy logger .warn() is deprecated, use .warning(): {hits}'
