"""The plug form a = η (ḡ_eff − ḡ_eff,ref) (validation/closure.py, "The plug form"): its drive
by hand, and η recovered from slab columns that move as one body, in two section lengths."""
import dataclasses

import numpy as np
import pytest

from continuum.validate import ParameterError
from validation.closure import DEM_RELEASE_SETTINGS, ReleaseSettings, plug_drive, slab_closure
from validation.slabs import Slabs

PLUG = dataclasses.replace(DEM_RELEASE_SETTINGS, form="plug", n_bootstrap=300)


def test_plug_drive_is_the_bed_mean_excess_over_each_rest():
    g = np.array([[9.0, 11.0], [9.0, 11.0], [12.0, 14.0], [13.0, 15.0], [10.0, 12.0]])
    mass = np.array([1.0, 3.0])
    valid = np.ones(g.shape, dtype=bool)
    valid[3, 1] = False                 # slab 1 lost beads at sample 3: only slab 0 counts
    # two cycles: rest 0–1 (mean bed drive 10.5), then rest at sample 3 alone
    out = plug_drive(g, mass, valid, ((0, 2, 2, 3), (3, 4, 4, 5)))
    assert out.shape == g.shape
    np.testing.assert_allclose(out[:, 0], out[:, 1])          # one value for every slab
    np.testing.assert_allclose(out[:3, 0], [0.0, 0.0, 13.5 - 10.5])
    np.testing.assert_allclose(out[3:, 0], [0.0, 11.5 - 13.0])
    assert np.all(np.isnan(plug_drive(g, mass, valid, ((2, 3, 3, 4),))[:2]))


def _plug_column(n_slabs: int, eta: float, seed: int) -> Slabs:
    """A column of ``n_slabs`` 0.5 mm slabs that moves as one body: at rest under its weight
    (held by the wall) until the outlet opens at 2 ms, when a suction adds a downward air force
    graded along the column (stronger near the outlet); from then on every slab accelerates
    at η × the extra air force over the column's mass, until 8 ms, when the injection stops it
    (it decelerates as fast as it sped up)."""
    dt, nt = 20e-6, 600
    t = np.arange(nt) * dt
    t_open, t_peak = 2e-3, 8e-3
    h = 0.5e-3
    mass = np.full(n_slabs, 2e-7)
    z_ref = (np.arange(n_slabs) + 0.5) * h
    extra = 3e-7 * (0.5 + z_ref / z_ref[-1])[None, :] * (t >= t_open)[:, None]   # N, down
    a = eta * extra.sum(axis=1) / mass.sum() * ((t >= t_open) & (t < t_peak))
    a[t >= t_peak] = -a[(t >= t_open) & (t < t_peak)][0]
    v = np.cumsum(a) * dt
    rng = np.random.default_rng(seed)
    v_slabs = v[:, None] + rng.normal(0.0, 2e-6, (nt, n_slabs))
    depth = z_ref[None, :] + np.cumsum(v, axis=0)[:, None] * dt
    weight_held = np.zeros((nt, n_slabs))        # the wall carries the weight: no air at rest
    return Slabs(time_s=t, depth_m=depth, velocity_m_s=v_slabs, air_force_n=weight_held + extra,
                 pressure_gradient_pa_m=np.zeros((nt, n_slabs)),
                 count=np.full((nt, n_slabs), 100), mass_kg=mass,
                 volume_m3=mass / 2500.0, reference_depth_m=z_ref,
                 reference_fraction=np.full(n_slabs, 0.58),
                 outlet_pressure_pa=np.where(t >= t_open, -40.0, 0.0) + 1e5,
                 outlet_open_time_s=t_open, outlet_close_time_s=float("nan"), tag_time_s=0.0,
                 p0_pa=1e5, tube_radius_m=1.5e-3, grain_density_kg_m3=2500.0,
                 section_length_m=n_slabs * h, gravity_m_s2=9.81)


@pytest.mark.parametrize("n_slabs", [16, 32])
def test_eta_of_a_column_moving_as_one_body_whatever_its_length(n_slabs):
    """η comes back within 2 % in a section and in one twice as long (the plug form's
    length test), with an interval that holds it; the slab accelerations it is fitted on
    are the same at every depth, as the form says."""
    res = slab_closure([_plug_column(n_slabs, 0.35, seed=n_slabs)], PLUG)
    assert res.j_closure == pytest.approx(0.35, rel=0.02)
    assert res.j_ci[0] < 0.35 * 1.02 and res.j_ci[1] > 0.35 * 0.98
    assert res.n_phases >= n_slabs - 4


def test_the_plug_form_has_no_deficit_length():
    with pytest.raises(ParameterError, match="deficit_length_m"):
        ReleaseSettings(form="plug", deficit_length_m=1e-3)
    with pytest.raises(ParameterError, match="form"):
        ReleaseSettings(form="block")


def _released_column(eta_per_release, seed: int, n_slabs: int = 16) -> Slabs:
    """:func:`_plug_column`'s column released several times (dem's ``protocol.releases``):
    each release is 6 ms of suction from rest, ended by an arch (it decelerates to rest), then
    6 ms at rest; release k accelerates at ``eta_per_release[k]`` × the extra air force."""
    dt, h = 20e-6, 0.5e-3
    n_rel = len(eta_per_release)
    t_open = 2e-3 + 12e-3 * np.arange(n_rel)
    t = np.arange(int(round((t_open[-1] + 12e-3) / dt))) * dt
    mass = np.full(n_slabs, 2e-7)
    z_ref = (np.arange(n_slabs) + 0.5) * h
    shape = 3e-7 * (0.5 + z_ref / z_ref[-1])
    suction = np.zeros(t.size, dtype=bool)
    a = np.zeros(t.size)
    for t0, eta in zip(t_open, eta_per_release):
        up = (t >= t0) & (t < t0 + 6e-3)
        down = (t >= t0 + 6e-3) & (t < t0 + 12e-3)
        suction |= up
        a[up] = eta * shape.sum() / mass.sum()
        a[down & (t < t0 + 12e-3)] = 0.0
        # the arch stops it in 3 ms: as fast a deceleration, then rest
        stop = (t >= t0 + 6e-3) & (t < t0 + 9e-3)
        a[stop] = -a[up][0] * 6e-3 / 3e-3
    v = np.cumsum(a) * dt
    rng = np.random.default_rng(seed)
    extra = shape[None, :] * suction[:, None]
    return Slabs(time_s=t, depth_m=z_ref[None, :] + np.cumsum(v)[:, None] * dt,
                 velocity_m_s=v[:, None] + rng.normal(0.0, 2e-6, (t.size, n_slabs)),
                 air_force_n=extra, pressure_gradient_pa_m=np.zeros((t.size, n_slabs)),
                 count=np.full((t.size, n_slabs), 100), mass_kg=mass,
                 volume_m3=mass / 2500.0, reference_depth_m=z_ref,
                 reference_fraction=np.full(n_slabs, 0.58),
                 outlet_pressure_pa=np.where(suction, -40.0, 0.0) + 1e5,
                 outlet_open_time_s=float(t_open[0]), outlet_close_time_s=float(t_open[0] + 6e-3),
                 tag_time_s=0.0, p0_pa=1e5, tube_radius_m=1.5e-3, grain_density_kg_m3=2500.0,
                 section_length_m=n_slabs * h, gravity_m_s2=9.81,
                 extra={"outlet_open_times_s": t_open, "outlet_close_times_s": t_open + 6e-3})


def test_beds_with_several_releases_are_the_clusters_and_are_tested_against_each_other():
    """Three beds of four releases each. Each bed's η is the mean of its own events and its
    error comes from their spread; the pooled interval resamples beds (their events share the
    bed). Beds that differ fail the beds' χ² and widen the interval; beds that do not, pass."""
    spread = [0.02, -0.01, 0.01, -0.02]          # event-to-event spread within a bed
    differ = [[eta + d for d in spread] for eta in (0.30, 0.35, 0.40)]
    alike = [[0.35 + d for d in np.roll(spread, k)] for k in range(3)]
    res_d = slab_closure([_released_column(e, seed=i) for i, e in enumerate(differ)], PLUG)
    res_a = slab_closure([_released_column(e, seed=i) for i, e in enumerate(alike)], PLUG)
    for res in (res_d, res_a):
        assert res.n_events == 12 and res.cluster_unit == "run"
        assert [g.n_clusters for g in res.per_run] == [4, 4, 4]
    assert [g.j_closure for g in res_d.per_run] == pytest.approx([0.30, 0.35, 0.40], rel=0.02)
    assert res_d.runs_test.p_value < 1e-3 and res_a.runs_test.p_value > 0.05
    assert res_d.runs_anova.p_value < 1e-3 and res_a.runs_anova.p_value > 0.05
    assert res_d.runs_anova.dof == 2
    assert res_d.j_closure == pytest.approx(0.35, rel=0.03)
    assert res_d.j_ci[0] < 0.35 < res_d.j_ci[1]
    width = lambda r: r.j_ci[1] - r.j_ci[0]                     # noqa: E731
    assert width(res_d) > 3 * width(res_a)


def test_rests_pick_the_plugged_release_or_the_arch_ones():
    """``rests``: the first release (from the plugged rest) alone, or the later ones."""
    etas = [0.30, 0.50, 0.52, 0.48]              # the plugged release differs from the others
    column = _released_column(etas, seed=7)
    plug = slab_closure([column], dataclasses.replace(PLUG, rests="plug"))
    arch = slab_closure([column], dataclasses.replace(PLUG, rests="arch"))
    assert plug.n_events == 1 and plug.j_closure == pytest.approx(0.30, rel=0.02)
    assert arch.n_events == 3 and arch.j_closure == pytest.approx(0.50, rel=0.02)
    with pytest.raises(ParameterError, match="rests"):
        ReleaseSettings(rests="arch")            # only with cycles = "opening"
    with pytest.raises(ParameterError, match="rests"):
        dataclasses.replace(PLUG, rests="blocked")
