"""A matplotlib figure on the Agg canvas, without pyplot (docs/architecture.md, "A library leaves
the process as it found it").

pyplot keeps global state: `matplotlib.use` switches the process's backend, and every figure it
makes is held by its figure manager until closed. A figure made here touches neither: it is a
`matplotlib.figure.Figure` with its own Agg canvas, drawn and written by `savefig` and then
garbage like any object. It also skips pyplot's import (about 0.3 s of CPU a process).
"""

from __future__ import annotations

from typing import Any, Literal


def agg_figure(figsize: tuple[float, float], dpi: float | None = None,
               layout: Literal["constrained", "compressed", "tight"] | None = None) -> Any:
    """A Figure of figsize inches (dpi: matplotlib's default when None; layout: e.g. "constrained"),
    on an Agg canvas of its own; `fig.subplots(...)` adds its axes, `fig.savefig(path)` writes it."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi, layout=layout)
    FigureCanvasAgg(fig)
    return fig
