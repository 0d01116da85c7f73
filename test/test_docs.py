"""The documentation holds together: links and anchors resolve, the README stays short, the graph picture covers the contract."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

from rrsa_msgs_py import contract as C

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]
LINK = re.compile(r'!?\[[^\]]*\]\(([^)\s]+)\)')
FENCE = re.compile(r'^(```|~~~)')


def _draw_graph() -> ModuleType:
    spec = importlib.util.spec_from_file_location('draw_graph', ROOT / 'scripts' / 'draw_graph.py')
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def _prose(text: str) -> list[str]:
    """The lines of a Markdown page outside fenced code blocks."""
    lines, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line.strip()):
            fenced = not fenced
            continue
        if not fenced:
            lines.append(line)
    return lines


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r'\[([^\]]*)\]\([^)]*\)', r'\1', heading.strip())
    text = text.lower()
    text = re.sub(r'[^\w\- ]', '', text)
    return text.replace(' ', '-')


def anchors(page: Path) -> set[str]:
    """Every heading anchor of ``page``, with GitHub's -1, -2 suffixes for repeated headings."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    for line in _prose(page.read_text()):
        m = re.match(r'^#{1,6}\s+(.*?)\s*#*\s*$', line)
        if not m:
            continue
        base = slug(m.group(1))
        n = seen.get(base, 0)
        out.add(base if n == 0 else f'{base}-{n}')
        seen[base] = n + 1
    return out


def _links(page: Path) -> list[str]:
    return [m.group(1) for line in _prose(page.read_text()) for m in LINK.finditer(line)]


def test_github_slugs_drop_punctuation_and_keep_hyphens() -> None:
    assert slug('Watch a run live (`--live`)') == 'watch-a-run-live---live'
    assert slug('The loop schedule (engine and graph alike)') == 'the-loop-schedule-engine-and-graph-alike'
    assert slug('Margins, transport delay') == 'margins-transport-delay'


@pytest.mark.parametrize('page', PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_and_anchor_of_the_page_resolves(page: Path) -> None:
    broken = []
    for target in _links(page):
        if re.match(r'^[a-z][a-z0-9+.-]*:', target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition('#')
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f'{target}: no such file')
        elif anchor and dest.suffix == '.md' and anchor not in anchors(dest):
            broken.append(f'{target}: no heading #{anchor} in {dest.relative_to(ROOT)}')
    assert not broken, f'{page.relative_to(ROOT)}: ' + '; '.join(broken)


def test_every_docs_page_is_linked_from_the_readme() -> None:
    linked = {(ROOT / t.partition('#')[0]).resolve() for t in _links(ROOT / 'README.md') if not t.startswith('http')}
    missing = [p.name for p in PAGES[1:] if p.resolve() not in linked]
    assert not missing


def _doc_files() -> list[Path]:
    """README.md and every text file under docs/, tracked or not yet (binary figures left out)."""
    listed = subprocess.run(['git', 'ls-files', 'README.md', 'docs'], cwd=ROOT, capture_output=True, text=True, check=True)
    files = {ROOT / f for f in listed.stdout.split()} | set(PAGES)
    return sorted(f for f in files if f.exists() and f.suffix in ('.md', '.txt', '.yaml', '.json', '.csv'))


def test_the_readme_and_docs_never_point_to_the_shared_notes_or_issue_numbers() -> None:
    bad = []
    for f in _doc_files():
        text = f.read_text()
        for pattern in (r'\.\./shared', r'SPEC\.md', r'\bissues? \d+'):
            if re.search(pattern, text, flags=re.I):
                bad.append(f'{f.relative_to(ROOT)}: {pattern}')
    assert not bad


def test_the_readme_is_at_most_200_lines_and_shows_both_commands_in_its_first_screen() -> None:
    lines = (ROOT / 'README.md').read_text().splitlines()
    assert len(lines) <= 200
    first = lines[:40]
    assert 'scripts/run_graph.sh' in first
    assert 'scripts/test.sh' in first
    assert first.index('scripts/run_graph.sh') < first.index('scripts/test.sh')


def test_the_drawn_graph_has_every_topic_and_node_of_the_contract(tmp_path: Path) -> None:
    dg = _draw_graph()
    out = tmp_path / 'graph.png'
    g = dg.draw(out)
    assert out.stat().st_size > 10_000
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    drawn = {x for edge in g.edges for x in edge}
    assert {t.name for t in C.TOPICS} <= drawn
    assert set(C.NODE_PACKAGES) <= drawn
    assert set(g.nodes) == set(C.NODE_PACKAGES)


def test_every_publisher_and_subscriber_of_the_contract_is_an_edge_of_the_graph() -> None:
    g = _draw_graph().build_graph()
    edges = set(g.edges)
    loop_nodes = [n for n in C.NODE_PACKAGES if n != C.NODE_RECORDER]
    for t in C.TOPICS:
        for entry in t.publishers:
            names = loop_nodes if entry.startswith('every node') else [entry.split(' (')[0]]
            assert all((n, t.name) in edges for n in names), (t.name, entry)
        for entry in t.subscribers:
            names = loop_nodes if entry.startswith('every node') else [entry.split(' (')[0]]
            assert all((t.name, n) in edges for n in names), (t.name, entry)
    # the recorder subscribes to every topic, and no edge names a node outside the contract
    assert all((t.name, C.NODE_RECORDER) in edges for t in C.TOPICS)
    assert {x for e in edges for x in e} == set(C.NODE_PACKAGES) | {t.name for t in C.TOPICS}
