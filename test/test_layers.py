"""The folders of tsic_ros are the layers of SPEC §2: every import points down.

Each module's imports (at any depth: a function-level import counts too) are read with
`ast` and checked against the table below; a failure names the importing module, the
imported one and the two layers.
"""

import ast
import os
import sys

import pytest

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'tsic_ros')

# layer: the layers it may import (besides itself and `base`, the package's top-level
# modules: exceptions, validation, config, topics, console). Lowest first.
LAYERS = {
    'base': set(),
    'control': set(),
    'plant': set(),
    'hal': {'control', 'plant'},
    'runtime': {'control', 'plant', 'hal'},
    'bag': set(),
    'sim': {'control', 'plant', 'hal', 'runtime'},
    'analysis': {'bag'},
    'nodes': {'control', 'plant', 'hal', 'runtime', 'bag'},
    'tools': {'control', 'plant', 'hal', 'runtime', 'bag', 'sim', 'analysis', 'nodes'},
}
# The console entry points import every command by name (importlib), at the very top.
ENTRY = 'cli'


def _folders():
    return sorted(d for d in os.listdir(ROOT)
                  if os.path.isfile(os.path.join(ROOT, d, '__init__.py')))


def _layer_of_module(dotted):
    """The layer of `tsic_ros.x.y`: its folder, or `base` for a top-level module."""
    parts = dotted.split('.')
    if len(parts) < 2:
        return 'base'
    if os.path.isdir(os.path.join(ROOT, parts[1])):
        return parts[1]
    return ENTRY if parts[1] == ENTRY else 'base'


def _imports(path):
    """Every `tsic_ros...` module the file imports, with its line."""
    tree = ast.parse(open(path, encoding='utf-8').read(), path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split('.')[0] == 'tsic_ros':
                    yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split('.')[0] != 'tsic_ros':
                continue
            if node.module == 'tsic_ros':
                for alias in node.names:  # from tsic_ros import hal
                    yield node.lineno, f'tsic_ros.{alias.name}'
            else:
                yield node.lineno, node.module


def _modules():
    for dirpath, _, files in os.walk(ROOT):
        for name in sorted(files):
            if name.endswith('.py'):
                path = os.path.join(dirpath, name)
                rel = os.path.relpath(path, os.path.dirname(ROOT))
                yield path, rel[:-3].replace(os.sep, '.').removesuffix('.__init__')


def upward_imports():
    """[(importer, imported, its layer, their layer)] for every import that points up."""
    bad = []
    for path, module in _modules():
        layer = _layer_of_module(module)
        if layer == ENTRY:
            continue
        for line, imported in _imports(path):
            target = _layer_of_module(imported)
            if target in (layer, 'base'):
                continue
            if target == ENTRY or target not in LAYERS.get(layer, set()):
                bad.append((f'{module}:{line}', imported, layer, target))
    return bad


def test_every_folder_is_a_layer():
    assert set(_folders()) == set(LAYERS) - {'base'}, \
        'a new folder of tsic_ros needs its place in LAYERS (and in the README table)'


def test_imports_point_down_only():
    bad = upward_imports()
    assert not bad, 'imports that point up:\n' + '\n'.join(
        f'  {who} imports {what} ({a} -> {b})' for who, what, a, b in bad)


def test_base_modules_import_only_base():
    for path, module in _modules():
        if _layer_of_module(module) != 'base':
            continue
        for line, imported in _imports(path):
            assert _layer_of_module(imported) == 'base', \
                f'{module}:{line} imports {imported}: a base module must stay below every layer'


@pytest.mark.parametrize('source,expected', [
    ('from tsic_ros.nodes import messages\n', 'nodes'),
    ('import tsic_ros.tools.bench\n', 'tools'),
    ('def f():\n    from tsic_ros import sim\n', 'sim'),
])
def test_checker_sees_an_upward_import(tmp_path, monkeypatch, source, expected):
    """The check itself fails on an import that points up, naming both modules."""
    (tmp_path / 'p.py').write_text(source)
    monkeypatch.setattr(sys.modules[__name__], '_modules',
                        lambda: iter([(str(tmp_path / 'p.py'), 'tsic_ros.control.probe')]))
    bad = upward_imports()
    assert len(bad) == 1
    who, what, layer, target = bad[0]
    assert who.startswith('tsic_ros.control.probe:') and layer == 'control'
    assert target == expected and what.startswith(f'tsic_ros.{expected}')
