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
