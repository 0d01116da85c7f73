"""Draw the node graph as rqt_graph shows it (node ellipses, topic boxes, publisher -> topic -> subscriber).

The picture comes from the contract's topic table (``rrsa_msgs_py.contract.TOPICS``), so it
cannot drift from what the nodes publish and subscribe. matplotlib only (Agg); the layout is a
simple layered one computed here (no graphviz on the lab machines):

    row 0  the loop nodes in step order
    row 1  the loop topics, each near its publisher
    row 2  the graph-wide topics (/clock, /bench/damping, /diagnostics, /parameter_events)
    row 3  the recorder, which subscribes to every topic

    .venv/bin/python scripts/draw_graph.py [--out docs/figures/node_graph.png]
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from rrsa_msgs_py import contract as C

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / 'docs' / 'figures' / 'node_graph.png'

#: Nodes in the order of the loop schedule (left to right), the recorder last.
NODE_ORDER: tuple[str, ...] = (
    'road_profile',
    'quarter_car',
    'compensator',
    'bench_plant',
    'rrsa_controller',
    'power_monitor',
    'recorder',
)


@dataclass(frozen=True)
class Graph:
    """Nodes, topics and directed edges (node -> topic for a publisher, topic -> node for a subscriber)."""

    nodes: tuple[str, ...]
    topics: tuple[str, ...]
    edges: tuple[tuple[str, str], ...]


def _node_names(entry: str, every: tuple[str, ...]) -> list[str]:
    """Node names of one publisher/subscriber entry of the table.

    ``'bench_plant (interlock)'`` -> ``['bench_plant']``; ``'every node (rclpy)'`` -> every node.
    """
    name = re.sub(r'\s*\(.*\)\s*$', '', entry).strip()
    if name == 'every node':
        return [n for n in every if n != C.NODE_RECORDER]
    return [name]


def _shared(t: C.TopicSpec) -> bool:
    """A topic of the whole graph rather than of the loop: not per step, or touching every node."""
    return not t.per_step or any(e.startswith('every node') for e in t.publishers + t.subscribers)


def build_graph() -> Graph:
    """The graph of the contract: every node named in the topic table, every topic, every edge."""
    every = tuple(C.NODE_PACKAGES)
    edges: list[tuple[str, str]] = []
    seen: set[str] = set()
    for t in C.TOPICS:
        for entry in t.publishers:
            for n in _node_names(entry, every):
                edges.append((n, t.name))
                seen.add(n)
        for entry in t.subscribers:
            for n in _node_names(entry, every):
                edges.append((t.name, n))
                seen.add(n)
    order = [n for n in NODE_ORDER if n in seen] + sorted(seen - set(NODE_ORDER))
    return Graph(tuple(order), tuple(t.name for t in C.TOPICS), tuple(dict.fromkeys(edges)))


#: Half sizes of the drawn shapes, data units: node ellipse semi-axes, topic box half height.
NODE_A, NODE_B = 1.1, 0.36
BOX_H = 0.2


def _box_half_width(name: str) -> float:
    return 0.055 * len(name) + 0.12


def _layout(g: Graph) -> dict[str, tuple[float, float]]:
    """x, y of every node and topic (data units).

    Loop nodes on top in step order, the loop topics below them (each near its publisher, in
    two staggered rows so that labels never touch), the graph-wide topics below those and the
    recorder, which subscribes to everything, at the bottom.
    """
    pos: dict[str, tuple[float, float]] = {}
    width = 2.6
    loop_nodes = [n for n in g.nodes if n != C.NODE_RECORDER]
    for i, n in enumerate(loop_nodes):
        pos[n] = (i * width, 4.2)
    span = (len(loop_nodes) - 1) * width
    rank = {n: i for i, n in enumerate(loop_nodes)}
    loop = [t for t in C.TOPICS if not _shared(t) and t.name in g.topics]
    # each loop topic under its (first) publisher, so that most arrows run straight down
    loop.sort(key=lambda t: rank.get(_node_names(t.publishers[0], g.nodes)[0], 0))
    step = span / max(len(loop) - 1, 1)
    for i, t in enumerate(loop):
        pos[t.name] = (i * step, 2.2 - (0.55 if i % 2 else 0.0))
    shared = [t.name for t in C.TOPICS if _shared(t) and t.name in g.topics]
    step = span / max(len(shared) - 1, 1)
    for i, name in enumerate(shared):
        pos[name] = (i * step, 0.2)
    if C.NODE_RECORDER in g.nodes:
        pos[C.NODE_RECORDER] = (span / 2, -1.3)
    return pos


def _rim(centre: tuple[float, float], towards: tuple[float, float], name: str, is_node: bool) -> tuple[float, float]:
    """Where the line from ``centre`` to ``towards`` leaves the shape drawn for ``name``."""
    dx, dy = towards[0] - centre[0], towards[1] - centre[1]
    if dx == 0.0 and dy == 0.0:
        return centre
    if is_node:
        t = 1.0 / ((dx / NODE_A) ** 2 + (dy / NODE_B) ** 2) ** 0.5
    else:
        hw = _box_half_width(name)
        t = min(hw / abs(dx) if dx else float('inf'), BOX_H / abs(dy) if dy else float('inf'))
    return centre[0] + t * dx, centre[1] + t * dy


def draw(out: Path, g: Graph | None = None) -> Graph:
    """Draw ``g`` (default: the contract's graph) into the PNG ``out``; returns the graph drawn."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse, FancyArrowPatch, FancyBboxPatch

    g = build_graph() if g is None else g
    pos = _layout(g)
    fig, ax = plt.subplots(figsize=(17, 9))
    hil_only = {t.name for t in C.TOPICS if t.modes == ('hil',)}
    vehicle_only = {t.name for t in C.TOPICS if t.modes == ('vehicle',)}
    shared = {t.name for t in C.TOPICS if _shared(t)}
    nodes = set(g.nodes)
    for src, dst in g.edges:
        topic = src if src in g.topics else dst
        if topic in shared:
            colour, lw, alpha = '#9aa5b1', 0.6, 0.6
        elif topic in hil_only:
            colour, lw, alpha = '#c0392b', 1.1, 0.85
        elif topic in vehicle_only:
            colour, lw, alpha = '#2e86c1', 1.1, 0.85
        else:
            colour, lw, alpha = '#333333', 1.1, 0.85
        a = _rim(pos[src], pos[dst], src, src in nodes)
        b = _rim(pos[dst], pos[src], dst, dst in nodes)
        ax.add_patch(
            FancyArrowPatch(a, b, arrowstyle='-|>', mutation_scale=12, lw=lw, color=colour, alpha=alpha, shrinkA=0, shrinkB=0)
        )
    for n in g.nodes:
        x, y = pos[n]
        ax.add_patch(Ellipse((x, y), 2 * NODE_A, 2 * NODE_B, facecolor='#fdebd0', edgecolor='#7e5109', lw=1.2, zorder=3))
        ax.text(x, y, n, ha='center', va='center', fontsize=10.5, zorder=4)
    for name in g.topics:
        x, y = pos[name]
        hw = _box_half_width(name)
        box = FancyBboxPatch(
            (x - hw, y - BOX_H), 2 * hw, 2 * BOX_H, boxstyle='square,pad=0', facecolor='#eaf2f8', edgecolor='#1b4f72', zorder=3
        )
        ax.add_patch(box)
        ax.text(x, y, name, ha='center', va='center', fontsize=8.5, family='monospace', zorder=4)
    xs = [p[0] for p in pos.values()]
    ys = [p[1] for p in pos.values()]
    ax.set_xlim(min(xs) - 1.4, max(xs) + 1.4)
    ax.set_ylim(min(ys) - 0.6, max(ys) + 0.6)
    ax.axis('off')
    ax.set_title(
        'RRSA HIL node graph, drawn from the contract: ellipses are nodes, boxes topics, arrows publisher -> topic -> '
        'subscriber\nred: hil mode only; blue: vehicle mode only; black: both modes; grey: graph-wide topics',
        fontsize=11,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches='tight')
    plt.close(fig)
    return g


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, default=DEFAULT_OUT, help='PNG to write (default docs/figures/node_graph.png)')
    args = ap.parse_args(argv)
    g = draw(args.out)
    print(f'{args.out}: {len(g.nodes)} nodes, {len(g.topics)} topics, {len(g.edges)} edges', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
