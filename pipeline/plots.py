"""The paper's control-signals figure: objective, strain and theta_hat over time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray


def plot_control_signals(series: dict[str, NDArray], path: str | Path, title: str) -> Path:
    """Write a PNG of one ESC insertion's time series (``InsertionResult`` columns)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "t_s" not in series or not len(series["t_s"]):
        raise ValueError("no ESC time series to plot (the CMA-ES baseline has none)")
    t_s = series["t_s"]
    theta_hat = series["theta_hat"]
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    axes[0].plot(t_s, series["objective"] * 1e3)
    axes[0].set_ylabel("objective L (mm)")
    axes[1].plot(t_s, series["strain_px"])
    axes[1].set_ylabel("strain (px)")
    for i, name in enumerate("xyz"):
        axes[2].plot(t_s, theta_hat[:, i] * 1e3, label=name)
    axes[2].set_ylabel("theta_hat (mm)")
    axes[2].legend(loc="upper left")
    for i, name in enumerate(("alpha", "beta", "gamma")):
        axes[3].plot(t_s, np.degrees(theta_hat[:, 3 + i]), label=name)
    axes[3].set_ylabel("theta_hat (deg)")
    axes[3].set_xlabel("time (s)")
    axes[3].legend(loc="upper left")
    axes[0].set_title(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
