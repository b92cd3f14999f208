"""The shared front-arrival primitive: first sample strictly above a threshold, −1 if none."""
import numpy as np

from continuum.fronts import first_above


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
