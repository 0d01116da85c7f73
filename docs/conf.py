"""Sphinx configuration of the manual: the README and docs/ (MyST Markdown) plus an API reference
of the pure cores (autodoc). Built by ``scripts/build_docs.sh`` with warnings as errors.

The source folder is the repository root (so that the README's links to ``docs/*.md`` and the
pages' links back to ``../README.md`` resolve as they do on a forge), restricted by
``include_patterns`` to the manual's own files; this file is found with ``sphinx-build -c docs``.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The cores are documented from the source tree, not from an install: the manual builds from a clone.
for pkg in ('rrsa_msgs_py', 'rrsa_qcm', 'rrsa_bench_sim', 'rrsa_compensator', 'rrsa_hil'):
    sys.path.insert(0, str(ROOT / 'src' / pkg))

_version = re.search(r'<version>([^<]+)</version>', (ROOT / 'src' / 'rrsa_hil' / 'package.xml').read_text())
assert _version is not None  # noqa: S101 - a package.xml without a version is a broken tree
project = 'RRSA HIL bench'
author = 'the RRSA HIL lab team'
copyright = '2026, the RRSA HIL lab team'
release = version = _version.group(1)

extensions = ['myst_parser', 'sphinx.ext.autodoc', 'sphinx.ext.mathjax', 'sphinx.ext.viewcode']
source_suffix = {'.md': 'markdown'}
root_doc = 'docs/index'
include_patterns = ['README.md', 'CHANGELOG.md', 'docs/**']
exclude_patterns = ['docs/conf.py', 'docs/figures/*.py']

# GitHub-style heading anchors: the pages link to each other as `page.md#some-heading`.
myst_heading_anchors = 6
myst_enable_extensions = ['dollarmath', 'colon_fence', 'deflist']
# Pages link to files that are not pages (scripts, configuration); those are not cross-references.
suppress_warnings: list[str] = []

autodoc_member_order = 'bysource'
autodoc_typehints = 'description'
autodoc_default_options = {'members': True, 'show-inheritance': True}
autodoc_mock_imports = ['rclpy']

# Docstring literal blocks are equations and tables, not Python.
highlight_language = 'none'
html_theme = 'alabaster'
html_title = f'RRSA HIL bench {release}'
html_show_sourcelink = False


def _range(spec: object) -> str:
    lo, hi = getattr(spec, 'lo', None), getattr(spec, 'hi', None)
    choices = getattr(spec, 'choices', None)
    if choices:
        return ', '.join(f'``{c}``' for c in choices)
    if lo is None and hi is None:
        return ''
    left = '(' if getattr(spec, 'lo_open', False) else '['
    return f'{left}{"-inf" if lo is None else f"{lo:g}"}, {"inf" if hi is None else f"{hi:g}"}]'


def _param_table(app: object, what: str, name: str, obj: object, options: object, lines: list[str]) -> None:
    """Append the parameter table (name, default, unit, range, meaning) to every ParamSet dataclass:
    the same metadata the nodes declare as ROS parameter descriptors, so the reference cannot drift."""
    from rrsa_msgs_py.params import ParamSet  # lazy: conf.py runs before sys.path holds src/

    if what != 'class' or not isinstance(obj, type) or not issubclass(obj, ParamSet) or obj is ParamSet:
        return
    specs = obj.specs()
    if not specs:
        return
    prefix = f' (ROS parameters of ``{obj.prefix}``)' if obj.prefix else ''
    lines += ['', f'**Parameters**{prefix}:', '', '.. list-table::', '   :header-rows: 1', '']
    lines += ['   * - name', '     - default', '     - unit', '     - range', '     - meaning']
    for field, (default, spec) in specs.items():
        ro = ' (read only)' if spec.read_only else ''
        text = spec.description.replace('|', '\\|').replace('*', '\\*')
        lines += [
            f'   * - ``{field}``',
            f'     - ``{default!r}``',
            f'     - {spec.units}',
            f'     - {_range(spec)}',
            f'     - {text}{ro}',
        ]
    lines.append('')


def setup(app: object) -> None:
    app.connect('autodoc-process-docstring', _param_table)  # type: ignore[attr-defined]
