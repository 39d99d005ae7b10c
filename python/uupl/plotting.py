"""Figures (matplotlib, drawn off-screen)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def pyplot() -> Any:
    """``matplotlib.pyplot`` with the off-screen Agg backend (imported on first use, so
    ``import uupl`` never loads matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def heat_maps(fig: Any, axes: Any, panels: Any, extent: tuple[float, float, float, float],
              points: np.ndarray | None = None, labels: tuple[str, str] = ("x", "y"),
              aspect: str = "equal", marked: Any = None) -> None:
    """Draws ``(title, values, cmap)`` panels as heat maps (``values[i, j]`` at the ``i``-th
    x and ``j``-th y of ``extent``) with a colour bar each; ``points`` (n, 2) are marked on
    the panels whose title is in ``marked`` (all when ``None``)."""
    for ax, (name, values, cmap) in zip(axes, panels, strict=True):
        im = ax.imshow(values.T, origin="lower", extent=extent, cmap=cmap, aspect=aspect)
        ax.set_title(name)
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        fig.colorbar(im, ax=ax, shrink=0.85)
        if points is not None and (marked is None or name in marked):
            ax.scatter(points[:, 0], points[:, 1], s=6, c="white", edgecolors="black",
                       linewidths=0.3)


def reward_maps(
    path: str | Path,
    truth: np.ndarray,
    mean: np.ndarray,
    std: np.ndarray,
    extent: tuple[float, float, float, float],
    points: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """Writes a PNG with the true reward, the learned mean and the unified std side by side.

    ``truth``, ``mean`` and ``std`` are 2-D arrays indexed ``[i, j]`` for the point
    ``(x = extent[0] + ..., y = extent[2] + ...)``, i.e. the first index runs along x.
    """
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.2), constrained_layout=True)
    panels = [("true reward", truth, "viridis"), ("learned mean", mean, "viridis"),
              ("unified std", std, "magma")]
    heat_maps(fig, axes, panels, extent, points, marked=("learned mean", "unified std"))
    if title:
        fig.suptitle(title)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
