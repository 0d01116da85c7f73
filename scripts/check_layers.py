"""Import layering of the workspace: no import cycle anywhere in src/, and rrsa_hil's
subpackages import only downwards, and so do the modules of a stacked subpackage (:data:`STACKED`,
e.g. rrsa_msgs_py.lockstep) (run by scripts/test.sh and by test/test_layers.py).

Every import counts, also one inside a function: a cycle hidden in a function is still a
cycle. Any import inside a function (of the workspace, a library or the standard library)
must say why on its line or the line above (a comment with "lazy"), e.g. to keep
``rrsa --help`` free of numpy and rclpy. Imports under ``if TYPE_CHECKING:`` are not edges.

Usage: python scripts/check_layers.py   (exit 1 and one line per violation)
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('rrsa_msgs_py', 'rrsa_qcm', 'rrsa_bench_sim', 'rrsa_compensator', 'rrsa_hil')

#: Package dependency direction (a package may import only those listed after it).
PACKAGE_ORDER = ('rrsa_hil', 'rrsa_compensator', 'rrsa_bench_sim', 'rrsa_qcm', 'rrsa_msgs_py')

#: rrsa_hil's layers, top to bottom; a module imports its own layer's siblings or lower layers.
#: Subpackages on one line are independent of each other.
HIL_LAYERS: tuple[tuple[str, ...], ...] = (
    ('cli',),
    ('tools',),
    ('graph', 'studies', 'nodes'),
    ('analysis',),
    ('bag',),
    ('sim',),
    ('config',),
    ('errors', 'output', 'netcheck', '__init__'),
)

#: Subpackages whose modules are stacked, top to bottom: a module imports only the modules below
#: it, and never its own package (the package's ``__init__`` re-exports them all, so that import
#: would be a cycle, hidden by the rule that edges to a package's ``__init__`` make none).
STACKED: dict[str, tuple[str, ...]] = {
    'rrsa_msgs_py.lockstep': ('lifetime', 'loop', 'spin', 'node', 'parameters', 'interfaces', 'realtime', 'safepoint', 'ring'),
}


@dataclass(frozen=True)
class Import:
    module: str  # importing module, dotted
    target: str  # imported module, dotted (within the workspace)
    line: int
    in_function: bool
    justified: bool


def module_name(path: Path, src: Path) -> str:
    rel = path.relative_to(src)
    parts = list(rel.parts[1:])  # drop the ament package folder
    parts[-1] = parts[-1][:-3]
    if parts[-1] == '__init__':
        parts = parts[:-1]
    return '.'.join(parts)


def source_files(src: Path) -> Iterator[Path]:
    for pkg in PACKAGES:
        yield from sorted((src / pkg / pkg).rglob('*.py'))


def _known(modules: set[str], dotted: str) -> str | None:
    """Longest workspace module that ``dotted`` names (a name imported from a module is not one)."""
    while dotted:
        if dotted in modules:
            return dotted
        dotted = dotted.rpartition('.')[0]
    return None


def _is_type_checking(node: ast.AST) -> bool:
    test = getattr(node, 'test', None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == 'TYPE_CHECKING')
        or (isinstance(test, ast.Attribute) and test.attr == 'TYPE_CHECKING')
    )


def imports_of(path: Path, modules: set[str], src: Path) -> list[Import]:
    name = module_name(path, src)
    is_pkg = path.name == '__init__.py'
    lines = path.read_text().splitlines()
    tree = ast.parse('\n'.join(lines), str(path))
    out: list[Import] = []

    def visit(node: ast.AST, in_func: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if _is_type_checking(child):
                continue  # annotations only: never executed, so never a cycle
            func = in_func or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            if isinstance(child, ast.Import | ast.ImportFrom):
                targets: list[str] = []
                if isinstance(child, ast.Import):
                    targets = [a.name for a in child.names]
                else:
                    base = child.module or ''
                    if child.level:
                        pkg = name if is_pkg else name.rpartition('.')[0]
                        for _ in range(child.level - 1):
                            pkg = pkg.rpartition('.')[0]
                        base = f'{pkg}.{base}' if base else pkg
                    targets = [f'{base}.{a.name}' for a in child.names]
                text = ' '.join(lines[max(0, child.lineno - 2) : child.end_lineno or child.lineno])
                justified = 'lazy' in text.lower()
                for t in targets:
                    known = _known(modules, t)
                    if known and known != name:
                        out.append(Import(name, known, child.lineno, in_func, justified))
                    elif not known and in_func:
                        # Outside the workspace (numpy, rclpy, stdlib): not an edge, but still an
                        # import inside a function that must say why.
                        out.append(Import(name, t.split('.')[0], child.lineno, in_func, justified))
                continue
            visit(child, func)

    visit(tree, False)
    return out


def hil_layer(module: str) -> int | None:
    parts = module.split('.')
    if parts[0] != 'rrsa_hil':
        return None
    top = parts[1] if len(parts) > 1 else '__init__'
    for i, layer in enumerate(HIL_LAYERS):
        if top in layer:
            return i
    return -1


def stacked_problem(module: str, target: str) -> str | None:
    """What is wrong with ``module`` importing ``target`` by :data:`STACKED` (None: nothing)."""
    pkg, _, own = module.rpartition('.')
    layers = STACKED.get(pkg)
    if layers is None:
        return None
    if own not in layers:
        return f'{module} is in no layer of STACKED[{pkg!r}]'
    if target == pkg:
        return f'{module} imports its own package {pkg} (import the module below it)'
    if not target.startswith(pkg + '.'):
        return None
    other = target[len(pkg) + 1 :].split('.')[0]
    if other not in layers:
        return f'{target} is in no layer of STACKED[{pkg!r}]'
    if layers.index(other) <= layers.index(own):
        return f'{module} imports {target}, not below it in STACKED[{pkg!r}]'
    return None


def find_cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = 0

    def strong(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in sorted(edges):
        if v not in index:
            strong(v)
    return out


def violations(root: Path = ROOT) -> list[str]:
    """Every layering problem of the workspace under ``root`` (its src/), one line each."""
    src = root / 'src'
    files = list(source_files(src))
    modules = {module_name(p, src) for p in files}
    problems: list[str] = []
    edges: dict[str, set[str]] = {}
    for path in files:
        seen: set[tuple[int, str]] = set()
        for imp in imports_of(path, modules, src):
            if (imp.line, imp.target) in seen:
                continue
            seen.add((imp.line, imp.target))
            where = f'{path.relative_to(root)}:{imp.line}'
            if imp.target not in modules:
                if not imp.justified:
                    problems.append(f'{where}: import of {imp.target} inside a function without a "lazy" reason')
                continue
            # A package's __init__ is imported by all its modules: edges to it do not make cycles.
            if not (imp.module.startswith(imp.target + '.')):
                edges.setdefault(imp.module, set()).add(imp.target)
            if imp.in_function and not imp.justified:
                problems.append(f'{where}: import of {imp.target} inside a function without a "lazy" reason')
            src_pkg, dst_pkg = imp.module.split('.')[0], imp.target.split('.')[0]
            if PACKAGE_ORDER.index(dst_pkg) < PACKAGE_ORDER.index(src_pkg):
                problems.append(f'{where}: {src_pkg} must not import {dst_pkg}')
            stacked = stacked_problem(imp.module, imp.target)
            if stacked:
                problems.append(f'{where}: {stacked}')
            a, b = hil_layer(imp.module), hil_layer(imp.target)
            if a is not None and b is not None:
                if a < 0 or b < 0:
                    problems.append(f'{where}: {imp.module} or {imp.target} is in no layer of HIL_LAYERS')
                elif b < a:
                    problems.append(f'{where}: {imp.module} (layer {HIL_LAYERS[a]}) imports upwards {imp.target}')
                elif a == b and a < len(HIL_LAYERS) - 1:
                    sa, sb = imp.module.split('.')[1], imp.target.split('.')[1]
                    if sa != sb:
                        problems.append(f'{where}: {imp.module} imports its independent sibling {imp.target}')
    for comp in find_cycles(edges):
        problems.append('import cycle: ' + ' <-> '.join(comp))
    return problems


def main() -> int:
    problems = violations()
    for p in problems:
        print(p)
    print(f'[layers] {len(problems)} violation(s)', file=sys.stderr)
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main())
