"""Figures of ``granpipe verify`` (matplotlib Agg, PNG), kept apart from the numerics.

- ``front_arrival.png``: decompaction-front arrival time against depth for the runs with air at
  p₀, at 4 p₀ and without air (check 5), with the fitted speeds;
- ``isentropic.png``: δp against δc in the trapped run after opening (check 4), with the
  consistent slope γp₀/(c̄(1−c̄)) and the paper's γp₀/(1−c̄).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from continuum.files import atomic_target

__all__ = ["plot_front_arrivals", "plot_isentropic"]


def _save(fig, path):
    path = Path(path)
    with atomic_target(path, ".png") as tmp:
        fig.savefig(tmp, dpi=120)
    return path


def plot_front_arrivals(path, fronts, depth_m, speeds_m_s, breaks_m=None):
    """``fronts``: label → arrival times after opening (s) per depth (NaN where none);
    ``breaks_m``: label → depth of the break between the front's branch next to the outlet and
    the screened branch above it (:func:`coupling.verify.front_arrival_regimes`), drawn as a
    dashed line in the label's colour."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for label, arrival in fronts.items():
        arr = np.asarray(arrival, dtype=float)
        (line,) = ax.plot(arr * 1e3, np.asarray(depth_m) * 1e3, "o-",
                          label=f"{label}: {speeds_m_s[label]:.3g} m/s")
        d_break = (breaks_m or {}).get(label)
        if d_break is not None:
            ax.axhline(d_break * 1e3, color=line.get_color(), ls="--", lw=0.8)
    ax.invert_yaxis()
    ax.set_xlabel("arrival after opening (ms)")
    ax.set_ylabel("depth below section top (mm)")
    ax.set_title("decompaction front (per-bead displacement by id)")
    ax.legend(fontsize=8, title="speed below the dashed break" if breaks_m else None,
              title_fontsize=8)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_isentropic(path, dc, dp, slope_consistent_pa, slope_paper_pa):
    """Scatter of δp against δc (the samples of :func:`coupling.verify.isentropic_samples`:
    interior bins, a window after opening) with the two predicted slopes."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(dc, dp, ".", ms=3, alpha=0.5, label="bins × samples")
    x = np.linspace(dc.min(), dc.max(), 2)
    ax.plot(x, slope_consistent_pa * x, "k-", label="γp₀/(c̄(1−c̄)) (consistent)")
    ax.plot(x, slope_paper_pa * x, "k--", label="γp₀/(1−c̄) (paper's line)")
    ax.set_xlabel("δc")
    ax.set_ylabel("δp (Pa)")
    ax.set_title("isentropic response after opening")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out
