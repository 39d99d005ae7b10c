"""Figures (matplotlib, drawn off-screen)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.2), constrained_layout=True)
    panels = [("true reward", truth, "viridis"), ("learned mean", mean, "viridis"),
              ("unified std", std, "magma")]
    for ax, (name, values, cmap) in zip(axes, panels, strict=True):
        im = ax.imshow(values.T, origin="lower", extent=extent, cmap=cmap, aspect="equal")
        ax.set_title(name)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        fig.colorbar(im, ax=ax, shrink=0.85)
        if points is not None and name != "true reward":
            ax.scatter(points[:, 0], points[:, 1], s=6, c="white", edgecolors="black",
                       linewidths=0.3)
    if title:
        fig.suptitle(title)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
