"""Figures without pyplot: the library never switches the plotting backend.

``matplotlib.pyplot`` keeps a global figure manager and a process-wide backend; a
library that calls ``matplotlib.use("Agg")`` takes a notebook user's inline backend
away. A :class:`matplotlib.figure.Figure` built directly needs neither: it draws on its
own Agg canvas when saved, is never registered with pyplot, and is freed with its last
reference (nothing to close).

:func:`subplots` and :func:`new_figure` are what the plotting functions call;
:func:`dirtcone.io.save_figure` writes a figure atomically.
"""

from __future__ import annotations

from typing import Any


def new_figure(**kwargs: Any):
    """A :class:`matplotlib.figure.Figure` (``figsize``, ``dpi``, ``layout``...), not
    registered with pyplot."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


#: the keyword arguments of :func:`matplotlib.pyplot.subplots` that are the figure's
_FIGURE_KW = ("figsize", "dpi", "layout", "constrained_layout", "tight_layout",
              "facecolor", "edgecolor", "frameon", "linewidth")


def subplots(nrows: int = 1, ncols: int = 1, **kwargs: Any):
    """``(fig, axes)`` as :func:`matplotlib.pyplot.subplots` returns them, without pyplot:
    the figure's keywords (``figsize``, ``constrained_layout``...) build the figure, the
    others go to :meth:`~matplotlib.figure.Figure.subplots` (``sharex``, ``gridspec_kw``,
    ``squeeze``...)."""
    fig = new_figure(**{k: kwargs.pop(k) for k in _FIGURE_KW if k in kwargs})
    return fig, fig.subplots(nrows, ncols, **kwargs)


def close(fig) -> None:
    """Nothing to do for a figure of :func:`new_figure` (pyplot never held it); a pyplot
    figure passed in is closed, so callers may hand either."""
    import sys

    if getattr(fig.canvas, "manager", None) is not None:     # pyplot's own figure
        sys.modules["matplotlib.pyplot"].close(fig)


class _Figures:
    """The three pyplot calls the plotting code uses (``subplots``, ``figure``,
    ``close``), as a drop-in namespace: ``plt = figures()``."""

    subplots = staticmethod(subplots)
    close = staticmethod(close)

    @staticmethod
    def figure(**kwargs: Any):
        return new_figure(**kwargs)

    @staticmethod
    def rc_context(rc=None):
        import matplotlib

        return matplotlib.rc_context(rc)


def figures() -> _Figures:
    """A pyplot-like namespace that builds :class:`~matplotlib.figure.Figure` objects."""
    return _Figures()
