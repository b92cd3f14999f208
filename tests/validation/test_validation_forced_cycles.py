"""Cycles of a forced record: from the outlet pressure's falls, and the release from rest."""
import dataclasses

import numpy as np

from validation.closure import forcing_cycles, opening_cycle
from validation.synthetic_slabs import synthetic_slabs


def _with_outlet(slabs, pressure):
    return dataclasses.replace(slabs, outlet_pressure_pa=pressure)


def test_forcing_cycles_start_at_each_suction_and_at_the_opening():
    s = synthetic_slabs()
    t = s.time_s
    i_open = int(np.searchsorted(t, s.outlet_open_time_s))
    p = np.full(t.size, s.p0_pa)
    # after the opening: suction for 40 samples, injection for 40, repeated
    k = np.arange(t.size) - i_open
    after = k >= 0
    p[after] = np.where((k[after] // 40) % 2 == 0, s.p0_pa - 40.0, s.p0_pa + 120.0)
    cycles = forcing_cycles(_with_outlet(s, p), half_window=3, reference_samples=10)
    starts = [c[2] for c in cycles]
    falls = [i_open + 80 * n for n in range(1, 1 + (t.size - i_open) // 80)
             if i_open + 80 * n < t.size]
    assert starts[0] == i_open and starts[1:] == falls[:len(starts) - 1]
    for (r0, r1, m0, m1), nxt in zip(cycles, starts[1:] + [t.size]):
        assert r1 == m0 - 3 and 1 <= r1 - r0 <= 10 and m1 == nxt
    # a record whose outlet is not forced has no forcing cycles
    assert forcing_cycles(_with_outlet(s, np.full(t.size, s.p0_pa)), 3, 10) == ()


def test_opening_cycle_runs_from_the_plugged_rest_to_the_first_change():
    s = synthetic_slabs()
    t = s.time_s
    i_open = int(np.searchsorted(t, s.outlet_open_time_s))
    p = np.full(t.size, s.p0_pa)
    p[i_open:] -= 40.0
    p[i_open + 50:] += 160.0
    ((r0, r1, m0, m1),) = opening_cycle(_with_outlet(s, p), half_window=3, reference_samples=10)
    assert (m0, m1) == (i_open, i_open + 50) and r1 == i_open - 3 and r1 - r0 == 10
