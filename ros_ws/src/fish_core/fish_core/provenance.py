"""Provenance, as Stytra keeps it: every run leaves its git revision and software versions next to
its data. Plain subprocess calls to git; nothing here raises (a missing git gives None)."""

from __future__ import annotations

import importlib
import platform
import subprocess
from pathlib import Path
from typing import Any

from .paths import project_root


def _git(root: Path, *args: str) -> str:
    try:
        return subprocess.run(['git', '-C', str(root), *args], capture_output=True, text=True,
                              timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ''


def git_revision(root: str | Path | None = None) -> dict[str, Any] | None:
    """{'revision': sha, 'dirty': bool (tracked files modified), 'branch': name} of the checkout at
    ``root`` (default: the repository this file lives in), or None outside a git checkout."""
    root = Path(root) if root is not None else repository_root()
    rev = _git(root, 'rev-parse', 'HEAD')
    if not rev:
        return None
    return {'revision': rev, 'dirty': bool(_git(root, 'status', '--porcelain', '--untracked-files=no')),
            'branch': _git(root, 'rev-parse', '--abbrev-ref', 'HEAD')}


def describe_revision(info: dict[str, Any] | None) -> str | None:
    """'sha' or 'sha+dirty' (the short form a report prints), None for None."""
    if not info:
        return None
    return info['revision'] + ('+dirty' if info.get('dirty') else '')


def repository_root() -> Path:
    """The git checkout this module lives in (a symlinked install resolves to the source tree), else
    the project root ($FISHRIG_ROOT or the working directory)."""
    for parent in Path(__file__).resolve().parents:
        if (parent / '.git').exists():
            return parent
    return project_root()


def software_versions(*modules: str) -> dict[str, str]:
    """Python, platform and the ``__version__`` of each importable module named (others skipped)."""
    out = {'python': platform.python_version(), 'platform': platform.platform()}
    for name in modules:
        try:
            out[name] = str(importlib.import_module(name).__version__)
        except (ImportError, AttributeError):
            continue
    return out
