"""Front detection and front-speed fitting (continuum/fronts.py): the crossing rule, the
episode scan, arrival times, and the one line fit."""
import numpy as np
import pytest

from continuum.fronts import arrival_times, crossings, first_above, fit_front


def test_first_above_matches_a_scan_along_either_axis():
    rng = np.random.default_rng(3)
    s = rng.normal(size=(40, 7))
    s[:, 2] = -5.0                                   # never crosses
    s[5, 4] = 0.8                                    # exactly at the threshold elsewhere: strict
    for axis in (0, 1):
        got = first_above(s, 0.8, axis=axis)
        lines = s.T if axis == 0 else s
        expected = [next((k for k, x in enumerate(line) if x > 0.8), -1) for line in lines]
        assert got.tolist() == expected
    assert first_above(s, 0.8)[2] == -1


def test_first_above_per_column_thresholds():
    s = np.array([[0.0, 0.0], [1.0, 1.0], [3.0, 3.0]])
    assert first_above(s, np.array([0.5, 2.0])).tolist() == [1, 2]


def test_the_episode_scan_starts_where_first_above_does():
    """With persistence 1, the first start of :func:`crossings` is :func:`first_above`'s sample
    (from sample 1 on: a crossing lies between two samples), and arrival_times is its time."""
    rng = np.random.default_rng(5)
    s = rng.normal(size=(60, 9))
    s[0] = -10.0
    s[:, 3] = -5.0                                   # never crosses
    on, off = crossings(s, np.full(9, 1.2), 1, 1, 4)
    first = first_above(s, 1.2, axis=0)
    assert on[:, 0].tolist() == first.tolist()
    t = np.linspace(0.0, 1.0, 60)
    arrival = arrival_times(t, s, 1.2)
    assert np.isnan(arrival[3])
    assert np.allclose(arrival[first >= 0], t[first[first >= 0]])
    # persistence: a one-sample spike is not a start
    spike = np.zeros((20, 1))
    spike[5] = 2.0
    spike[10:] = 2.0
    on, _ = crossings(spike, np.array([1.0]), 1, 3, 2)
    assert on[0, 0] == 10


def test_a_scan_started_flowing_finds_the_first_persistent_stop_per_column():
    """``flowing=True`` from a per-column start: the first event is a stop, at the first
    sample from that column's start on where the signal stays at or below θ for the
    persistence; a brief dip does not count, and a column already below at its start stops
    there."""
    s = np.full((30, 3), 2.0)
    s[8, 0] = 0.0                                    # a one-sample dip: not a stop
    s[15:, 0] = 0.0                                  # column 0 stops at 15
    s[5:, 1] = 0.0                                   # column 1 is below before its start (12)
    s[3:, 2] = 0.0                                   # column 2 stops at 3, before its start (20)
    s[20:22, 2] = 2.0                                # and is briefly above from its start
    on, off = crossings(s, np.ones(3), np.array([2, 12, 20]), 3, 1, flowing=True)
    assert on[:, 0].tolist() == [-1, -1, -1]
    assert off[:, 0].tolist() == [15, 12, 22]
    # a column whose start lies past the end is not scanned
    _, off = crossings(s, np.ones(3), np.array([2, 12, 30]), 3, 1, flowing=True)
    assert off[2, 0] == -1


def test_one_front_fit_robust_or_least_squares():
    z = np.linspace(0.0, 0.02, 21)
    t = (0.02 - z) / 8.0                             # running up at 8 m/s: w = dz/dt = −8
    for robust in (True, False):
        fit = fit_front(z, t, robust=robust)
        assert fit.velocity_m_s == pytest.approx(-8.0, rel=1e-9)
        assert fit.speed_m_s == pytest.approx(8.0, rel=1e-9)
        assert not fit.two_branches
    assert fit_front(z[:2], t[:2]) is None
    lo, hi = fit_front(z, t + np.random.default_rng(0).normal(0, 1e-5, z.size)).speed_ci_m_s
    assert lo < 8.0 < hi
