"""The air hook's refresh (coupling/hook.py: binning, then one fused compiled call for the air
substeps, gradients, force coefficients and split; coupling/_kernels_refresh.py) gives, bit for
bit, what the hook computed before with the kernels called one by one and numpy between them
(written out here as the reference), natively and with the JIT, in a tube and through the cone,
with face fluxes and with beads larger than a bin, forced or not, with substeps."""
import numpy as np
import pytest

from continuum.relations import PARTICLE_FRACTION_CAP
from coupling import native
from coupling.air import air_step, face_gradients, permeability_per_bin
from coupling.binning import (bin_averages, bin_particles_and_faces, bin_particles_general,
                              split_to_particles, split_to_particles_general)
from coupling.forces import bin_force_coefficients
from coupling.hook import AirCoupling
from coupling.params import AirParams
from dem.config import config_from_mapping


class _Engine:
    """Stand-in for dem's engine: the per-atom views the hook reads and writes."""

    comm = None
    dt_s = 1e-6

    def __init__(self, x, v, r, native_force):
        self.x, self.v, self.r = x, v, r
        n = len(r)
        self.fields = {"air_force_a": np.zeros(n), "air_drag_b": np.zeros(n),
                       "Ksl": np.zeros(n), "dragforce": np.zeros((n, 3))}
        self.native_force = native_force

    def positions(self):
        return self.x

    def velocities(self):
        return self.v

    def radii(self):
        return self.r

    def masses(self):
        return 2500.0 * 4.0 / 3.0 * np.pi * self.r ** 3

    def ids(self):
        return np.arange(1, len(self.r) + 1, dtype=np.int32)

    def images(self):
        return np.zeros((len(self.r), 3), dtype=np.int64)

    def extract_fix_peratom(self, name):
        return self.fields[name]

    def extract_fix_peratom_array(self, name, ncol):
        return self.fields[name]

    def force_fields(self):
        if self.native_force:
            return self.fields["air_force_a"], self.fields["air_drag_b"]
        return self.fields["dragforce"][:, 2], self.fields["Ksl"]


class _Reference:
    """The hook's refresh as it was: kernels one by one, numpy glue (AirColumn.step,
    AirColumn.end_pressures, AirCoupling._bin and _apply_forces before the fused kernel)."""

    def __init__(self, hook):
        col = hook.column
        self.hook, self.p = hook, hook.params
        self.mass, self.pressure = col.mass_kg_m2.copy(), col.pressure_pa.copy()
        self.flux = col.face_flux_kg_m2_s.copy()
        self.k, self.w_col = col.permeability_m2.copy(), col.face_advection_m_s.copy()
        self.bot_p = col.bot_p_pa
        self.c, self.v = hook.c.copy(), hook.v.copy()
        self.w = hook.face_advection.copy() if hook._two_bins else None
        self.q_air = 0.0

    def bin(self, x, v, r):
        h = self.hook
        nb = h.n_bins
        slot, lower = np.empty(len(r), dtype=np.intp), np.empty(len(r))
        if h._two_bins:
            vol, mom, area, flux = bin_particles_and_faces(x, v, r, h.z_top_m, h.h_m, nb, slot,
                                                           lower)
            self.c, self.v, self.w = bin_averages(vol, mom, area, flux, h.bin_volume_m3,
                                                  h.area_m2)
        else:
            vol, mom = bin_particles_general(x, v, r, h.z_top_m, h.h_m, nb)
            area = flux = None
            self.c = vol / h.bin_volume_m3
            filled = vol > 1e-9 * h.bin_volume_m3
            self.v = np.where(filled, mom / np.where(filled, vol, 1.0), 0.0)
            self.w = None
        if h.through_cone:
            self.c = self.c / h.bin_area_ratio
            if area is not None:
                face_area = h.area_m2 * h.face_area_ratio
                v_face = np.where(area > 0.0, flux / np.where(area > 0.0, area, 1.0), 0.0)
                self.w = (1.0 - np.minimum(area / face_area, PARTICLE_FRACTION_CAP)) * v_face
                self.outlet_q = float(flux[-1]) / h.area_m2
            else:
                self.outlet_q = float(self.c[-1] * self.v[-1] * h.bin_area_ratio[-1])
        else:
            self.outlet_q = float(self.c[-1] * self.v[-1])
        return slot, lower

    def end_pressures(self):
        col, p, h = self.hook.column, self.p, self.hook.h_m
        p_top = col.top_p_pa
        if col.top_kind != 0:
            g = p.viscosity_pa_s * self.w_col[0] / self.k[0]
            p_top = self.pressure[0] - 0.5 * h * g
        p_bot = self.bot_p
        if col.bot_kind != 0:
            g = p.viscosity_pa_s * self.w_col[-1] / self.k[-1]
            p_bot = self.pressure[-1] + 0.5 * h * g
        return float(p_top), float(p_bot)

    def step(self, dt):
        col, p, hook = self.hook.column, self.p, self.hook
        phi = 1.0 - np.minimum(self.c, PARTICLE_FRACTION_CAP)
        self.k = permeability_per_bin(self.c, p)
        if self.w is None:
            w = np.empty(hook.n_bins + 1)
            pv = phi * self.v
            w[1:-1] = 0.25 * (phi[:-1] + phi[1:]) * (self.v[:-1] + self.v[1:])
            w[0], w[-1] = pv[0], pv[-1]
        else:
            w = self.w
        self.w_col = w
        k = self.k
        if hook.bin_area_ratio is not None:
            phi, k, w = phi * hook.bin_area_ratio, k * hook.bin_area_ratio, w * hook.face_area_ratio
        self.mass, self.pressure, self.flux = air_step(
            self.mass, phi, w, k, float(dt), hook.h_m, float(p.viscosity_pa_s), col.n_exp,
            col.p_ref_pa, col.rho_ref_kg_m3, col.top_kind, col.top_p_pa, col.bot_kind, self.bot_p,
            int(p.newton_iterations))
        p_top, _ = self.end_pressures()
        q_top = float(self.flux[0]) / (col.rho_ref_kg_m3 * (p_top / col.p_ref_pa)
                                       ** (1.0 / col.n_exp))
        self.q_air += dt * q_top

    def forces(self, x, r, slot, lower, out_a, out_b):
        hook = self.hook
        p_top, p_bot = self.end_pressures()
        g = face_gradients(self.pressure, p_top, p_bot, hook.h_m)
        self.gradient = 0.5 * (g[:-1] + g[1:])
        a, b = bin_force_coefficients(self.c, self.v, self.gradient, self.k,
                                      self.p.viscosity_pa_s, self.p.c_floor)
        if hook._two_bins:
            split_to_particles(slot, lower, r, -a, b, out_a, out_b)
        else:
            split_to_particles_general(x, r, hook.z_top_m, hook.h_m, -a, b, out_a, out_b)


def _same(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, what
    assert np.array_equal(a, b), f"{what}: max |diff| {np.max(np.abs(a - b))}"


CASES = {
    "tube": {},
    "cone, 2 substeps, forced": {"column_bottom": "aperture", "air_substeps": 2,
                                 "outlet_forcing": "sine", "outlet_amplitude_pa": 300.0,
                                 "outlet_period_s": 2e-5},
    "closed ends, fixed K": {"top_boundary": "closed", "bottom_boundary": "closed",
                             "permeability": "fixed", "permeability_m2": 1e-11},
    "beads larger than a bin": {"bin_width_m": 0.15e-3, "bottom_boundary": "closed"},
    "cone, beads larger than a bin": {"bin_width_m": 0.15e-3, "column_bottom": "aperture"},
}


@pytest.mark.parametrize("jit", [False, True], ids=["native", "jit"])
@pytest.mark.parametrize("native_force", [True, False], ids=["compiled", "implicit"])
@pytest.mark.parametrize("case", list(CASES))
def test_refresh_equals_the_kernels_one_by_one(case, native_force, jit, monkeypatch, tmp_path):
    if jit:      # the hook on the JIT kernels (the reference stays native)
        import coupling.air
        import coupling.hook

        for module, names, source in (
                (coupling.hook, ("bin_fields", "bin_particles_and_faces", "bin_particles_general",
                                 "max_two_bins"), "coupling._kernels_binning"),
                (coupling.air, ("column_step", "_end_pressures", "_cell_gradients"),
                 "coupling._kernels_air")):
            for name in names:
                monkeypatch.setattr(module, name, native.jit_function(source, name.lstrip("_")))
        for name in ("refresh", "bin_and_refresh"):
            monkeypatch.setattr(coupling.hook, f"air_{name}",
                                native.jit_function("coupling._kernels_refresh", name))
    cfg = config_from_mapping({"geometry": {"section_length_m": 3e-3}})
    params = AirParams.from_mapping({"permeability_scale": 0.01, "sample_interval_s": 5e-6,
                                     **CASES[case]})
    hook = AirCoupling(params, cfg, record=True)
    hook.native_force = native_force
    rng = np.random.default_rng(5)
    n = 3000
    x = np.zeros((n, 3))
    x[:, :2] = rng.uniform(-0.8e-3, 0.8e-3, (n, 2))
    x[:, 2] = np.sort(rng.uniform(0.0, hook.z_top_m + 2e-4, n))      # sorted like LIGGGHTS'
    v = rng.normal(0.0, 0.05, (n, 3))
    r = rng.uniform(75e-6, 100e-6, n)
    engine = _Engine(x, v, r, native_force)
    hook.start(engine, 0.0, tmp_path)
    ref = _Reference(hook)
    slot, lower = ref.bin(x, v, r)
    ref_a, ref_b = np.zeros(n), np.zeros(n)
    ref.forces(x, r, slot, lower, ref_a, ref_b)
    out_a, out_b = engine.force_fields()
    _same(out_a, ref_a, "start: a")
    _same(out_b, ref_b, "start: b")
    t = 0.0
    for step in range(1, 6):
        x[:, 2] -= v[:, 2] * 2e-6 + 1e-6 * step
        v[:, 2] += rng.normal(0.0, 0.01, n)
        t_new = t + 2e-6
        hook.after_steps(engine, step, t_new)
        slot, lower = ref.bin(x, v, r)
        n_sub = params.air_substeps
        dt = t_new - t
        for k in range(n_sub):
            if hook.forced:
                ref.bot_p = hook.outlet_pressure_pa(t + (k + 1) * dt / n_sub)
            ref.step(dt / n_sub)
        ref.forces(x, r, slot, lower, ref_a, ref_b)
        t = t_new
        col = hook.column
        for what, got, want in (("c", hook.c, ref.c), ("v", hook.v, ref.v),
                                ("mass", col.mass_kg_m2, ref.mass),
                                ("p", col.pressure_pa, ref.pressure),
                                ("flux", col.face_flux_kg_m2_s, ref.flux),
                                ("K", col.permeability_m2, ref.k),
                                ("w", col.face_advection_m_s, ref.w_col),
                                ("gradient", hook.gradient_pa_m, ref.gradient),
                                ("a", out_a, ref_a), ("b", out_b, ref_b)):
            _same(got, want, f"step {step}: {what}")
        assert hook.outlet_q_m_s == ref.outlet_q
        assert col.bot_p_pa == ref.bot_p
        assert np.any(out_a != 0.0)
        if hook.recorder._acc_time == 0.0:
            ref.q_air = 0.0             # the hook sampled: its recorder's averages restart
        else:
            assert hook.recorder._acc_q_air == ref.q_air
