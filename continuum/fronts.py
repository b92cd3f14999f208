"""Where a front has arrived: the first sample at which a signal rises above a threshold.

The shared primitive of front detection in granpipe. A front passing a depth is seen as a
signal there (grain speed, downward displacement, a flow indicator) first exceeding a
threshold; the arrival times against depth, or the front positions against time, are then
fitted by the caller's own estimator: the first upward sweep of the tube model
(continuum/tube_analysis.py, least squares), the verify bed's bead displacements
(coupling/verify.py, one or two straight branches), and DEM cycles in validation/fronts.py,
whose per-bin event scanner adds persistence and stop events to the same crossing rule.
"""
from __future__ import annotations

import numpy as np

__all__ = ["first_above"]


def first_above(signal, threshold, axis: int = 0) -> np.ndarray:
    """Index along ``axis`` of the first element of ``signal`` strictly above ``threshold``.

    Parameters
    ----------
    signal : array
        E.g. (nt, nz): time along axis 0 gives arrival samples per depth; along axis 1 the
        first depth reached per time.
    threshold : float or array broadcastable to ``signal``

    Returns
    -------
    ndarray of int
        ``signal``'s shape without ``axis``; −1 where the signal never exceeds the threshold.
    """
    above = np.asarray(signal) > threshold
    return np.where(above.any(axis=axis), np.argmax(above, axis=axis), -1)
