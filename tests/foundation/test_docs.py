"""The docs stay true: the README is a short doorway whose first block holds the two commands, every
repository path the docs name exists, the interfaces and the tools' rclpy users they list are the real
ones, and no doc points outside the repository."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = sorted([ROOT / 'README.md', ROOT / 'tools' / 'README.md', *(ROOT / 'docs').glob('*.md'),
               *(ROOT / 'ros_ws' / 'src').glob('*/README.md')])
# a repository path in backticks or a link: top folder, then at least one more component
TOP = r'(?:ros_ws|tools|tests|bench|config|docs|scripts|requirements)'
PATH = re.compile(r'(?<![\w./-])(' + TOP + r'/[\w./*<>-]*[\w/*>])')
# placeholders and outputs a doc names on purpose
NOT_A_PATH = re.compile(r'[*<>]|\b(NAME|PKG|EXE|MODULE|DIR|BAG)\b')
# what the rig's set-up writes there (background, classifier, calibration): absent on a fresh clone
MADE_AT_THE_RIG = 'config/rig'


def _first_shell_block(text):
    match = re.search(r'```(?:bash|sh|shell|console)?\n(.*?)```', text, re.S)
    assert match, 'README.md has no shell block'
    return [line for line in match.group(1).splitlines() if line.strip() and not line.startswith('#')]


def test_readme_is_a_doorway_with_the_two_commands():
    text = (ROOT / 'README.md').read_text()
    assert len(text.splitlines()) <= 150, 'README.md is a doorway: at most 150 lines, depth goes to docs/'
    assert _first_shell_block(text) == ['scripts/main', 'scripts/test']
    assert 'scripts/test' in (ROOT / '.ci' / 'run').read_text(), '.ci/run must call the README test command'


@pytest.mark.parametrize('doc', DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_paths_named_in_docs_exist(doc):
    missing = []
    for lineno, line in enumerate(doc.read_text().splitlines(), 1):
        for match in PATH.finditer(line):
            path = match.group(1).rstrip('.')
            cut_short = line.startswith('...', match.end())     # a generated page's elided value
            if cut_short or NOT_A_PATH.search(path) or path.startswith(MADE_AT_THE_RIG):
                continue
            if not ((ROOT / path).exists() or (doc.parent / path).exists()):
                missing.append(f'{doc.relative_to(ROOT)}:{lineno}: {path}')
    assert not missing, 'docs name files that do not exist:\n' + '\n'.join(missing)


@pytest.mark.parametrize('doc', DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_docs_stay_inside_the_repository(doc):
    text = doc.read_text()
    assert '../shared' not in text
    assert str(ROOT) + '/' not in text


def test_interfaces_listed_are_the_real_ones():
    pkg = ROOT / 'ros_ws' / 'src' / 'fish_msgs'
    real = {f'{p.parent.name}/{p.stem}' for p in [*pkg.glob('msg/*.msg'), *pkg.glob('srv/*.srv')]}
    listed = set(re.findall(r'^\| `((?:msg|srv)/\w+)`', (pkg / 'README.md').read_text(), re.M))
    assert listed == real, f'fish_msgs README lists {sorted(listed)}, the package has {sorted(real)}'


def _imports_rclpy(path):
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ''] if isinstance(node, ast.ImportFrom) else [])
        if any(n.split('.')[0] == 'rclpy' for n in names):
            return True
    return False


def test_architecture_names_every_rclpy_user_among_the_tools():
    real = {p.stem for p in (ROOT / 'tools' / 'fishrig_tools').glob('*.py') if _imports_rclpy(p)}
    text = (ROOT / 'docs' / 'architecture.md').read_text()
    match = re.search(r'<!-- rclpy-users:begin -->(.*?)<!-- rclpy-users:end -->', text, re.S)
    assert match, 'docs/architecture.md lacks the rclpy-users block'
    listed = set(re.findall(r'`(\w+)\.py`', match.group(1)))
    assert listed == real, f'architecture.md names {sorted(listed)}; these import rclpy: {sorted(real)}'
