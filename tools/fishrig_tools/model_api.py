"""docs/model-api.md, the reference of the core, generated from fish_core itself.

  python -m fishrig_tools.model_api            # rewrite docs/model-api.md
  python -m fishrig_tools.model_api --check    # exit 1 if docs/model-api.md is not current

One section per module: the module's docstring, then every public class and function with its
signature and the first paragraph of its docstring. The test suite runs --check, so the reference can
never drift from the code.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import pkgutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / 'docs' / 'model-api.md'
ON_DEMAND = {'fast': 'numba', 'gym_env': 'gymnasium'}

HEADER = """# fish_core reference

The pure core of fishrig (`ros_ws/src/fish_core`, never imports rclpy): the paper's model and the
concepts more than one package needs. One section per module; generated from the code by
`python -m fishrig_tools.model_api` (a test checks it is current). Conventions everywhere:
`direction = +1` guides right (target x = 1), `-1` left; the mirrored cell frame has cell W-1 at the
target end; times in seconds, positions in viewport units. The choices made where the paper is silent
are in `ros_ws/src/fish_core/README.md`.
"""


def _first_paragraph(doc: str | None) -> str:
    if not doc:
        return ''
    text = inspect.cleandoc(doc).split('\n\n')[0].strip()
    return ' '.join(text.split())


def _annotation(a) -> str:
    if a is inspect.Parameter.empty or a is inspect.Signature.empty:
        return ''
    return a if isinstance(a, str) else inspect.formatannotation(a)


def _signature(obj) -> str:
    """(name: type = default, ...) -> type, annotations as written in the source."""
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return '(...)'
    parts = []
    for p in sig.parameters.values():
        text = ('*' if p.kind is p.VAR_POSITIONAL else '**' if p.kind is p.VAR_KEYWORD else '') + p.name
        ann = _annotation(p.annotation)
        if ann:
            text += f': {ann}'
        if p.default is not p.empty:
            text += (' = ' if ann else '=') + repr(p.default)
        parts.append(text)
    ret = _annotation(sig.return_annotation)
    return f'({", ".join(parts)})' + (f' -> {ret}' if ret else '')


def _public(module):
    names = getattr(module, '__all__', None)
    for name, obj in vars(module).items():
        if name.startswith('_') or (names is not None and name not in names):
            continue
        if getattr(obj, '__module__', None) != module.__name__:
            continue
        if inspect.isclass(obj) or inspect.isfunction(obj) or type(obj).__name__ == 'CPUDispatcher':
            yield name, obj


def _constants(module):
    for name, obj in vars(module).items():
        if name.isupper() and not name.startswith('_') and isinstance(obj, (int, float, str, tuple, dict)):
            text = repr(obj)
            yield name, text if len(text) <= 90 else text[:87] + '...'


def render() -> str:
    import fish_core
    out = [HEADER]
    mods = sorted(m.name for m in pkgutil.iter_modules(fish_core.__path__))
    for name in mods:
        mod = importlib.import_module(f'fish_core.{name}')
        out.append(f'\n## `fish_core.{name}`\n')
        if name in ON_DEMAND:
            out.append(f'Imported on demand (needs {ON_DEMAND[name]}), not by `import fish_core`.\n')
        out.append(inspect.cleandoc(mod.__doc__ or '(no module docstring)') + '\n')
        consts = list(_constants(mod))
        if consts:
            out.append('Constants: ' + '; '.join(f'`{n} = {v}`' for n, v in consts) + '.\n')
        for pname, obj in _public(mod):
            if inspect.isclass(obj):
                doc = _first_paragraph(obj.__doc__)
                if doc.startswith(f'{pname}('):     # a dataclass's generated docstring: the signature again
                    doc = ''
                out.append(f'- **class `{pname}{_signature(obj)}`**' + (f': {doc}' if doc else ''))
                for mname, member in vars(obj).items():
                    if mname.startswith('_') or not (inspect.isfunction(member) or isinstance(
                            member, (property, staticmethod, classmethod))):
                        continue
                    func = (member.fget if isinstance(member, property)
                            else getattr(member, '__func__', member))
                    sig = '' if isinstance(member, property) else _signature(func)
                    doc = _first_paragraph(func.__doc__)
                    out.append(f'  - `{pname}.{mname}{sig}`' + (f': {doc}' if doc else ''))
            else:
                doc = _first_paragraph(obj.__doc__)
                out.append(f'- `{pname}{_signature(obj)}`' + (f': {doc}' if doc else ''))
        out.append('')
    return '\n'.join(out).rstrip() + '\n'


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='python -m fishrig_tools.model_api', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--check', action='store_true', help='only check that docs/model-api.md is current')
    args = p.parse_args(argv)
    text = render()
    if args.check:
        if DOC.exists() and DOC.read_text() == text:
            return 0
        print(f'{DOC} is not current: run python -m fishrig_tools.model_api', file=sys.stderr)
        return 1
    DOC.write_text(text)
    print(f'wrote {DOC} ({len(text.splitlines())} lines)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
