"""The one figure factory of the analysis plots and the studies: matplotlib, Agg canvas, no pyplot.

A :func:`figure` is a plain ``matplotlib.figure.Figure`` with the Agg canvas attached (no pyplot
state, no GUI backend, safe in worker processes) and ``constrained`` layout; :func:`save` writes
it as PNG. matplotlib is imported on the first figure, not with this module, so whatever only
computes (a study's compute function, ``rrsa --help``) never loads it.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Resolution of the saved PNGs, dots per inch (the analysis plots use their own, 110).
DPI = 120


def figure(
    nrows: int = 1,
    ncols: int = 1,
    size: tuple[float, float] = (8.0, 5.0),
    *,
    dpi: float | None = None,
    grid: float | None = None,
    **subplot_kw: Any,
) -> tuple[Figure, Any]:
    """A Figure of ``size`` inches and its ``nrows`` x ``ncols`` axes array (always 2-D).

    ``dpi``: the figure's own resolution (default matplotlib's); ``grid``: draw a grid of that
    alpha on every axes; ``subplot_kw``: ``sharex``, ``sharey``, ... of ``Figure.subplots``.
    """
    # lazy: matplotlib only when something is drawn (rrsa --help and the studies' compute stay free of it)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure  # lazy: as above

    fig = Figure(figsize=size, layout='constrained') if dpi is None else Figure(figsize=size, dpi=dpi, layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **subplot_kw)
    if grid is not None:
        for ax in axes.flat:
            ax.grid(True, alpha=grid)
    return fig, axes


def save(fig: Figure, path: Path, dpi: float = DPI) -> Path:
    """Write ``fig`` to ``path`` (PNG at ``dpi``); returns ``path``."""
    fig.savefig(path, dpi=dpi)
    return path
