"""Synthetic Lagrangian slabs with a KNOWN J: the J closure integrated on a 1D slab column.

Used to test that the release-phase estimator (validation/closure.py) recovers J, and that
the pooled regression over all phases does not (SPEC §4.10).

Construction (SPEC §3 convention: z down from the section top, v down positive, SI)
-----------------------------------------------------------------------------------
``n_slabs`` slabs of equal grain volume fill a section of length L; slab k has a static
packing c_ref,k (a uniform value with a small frozen slab-to-slab structure). The last slab
is a *piston* standing for the outlet: its motion is prescribed. Each cycle c:

1. **Release** (the closure). At t_o,c the outlet opens: the piston accelerates to the
   outlet speed V_out over ``outlet_ramp_s``. Every slab obeys

       d v_k/dt = J (c_max − c_k) g_eff,k,   c_max − c_k = c_ref,k (1 − H_ref,k/H_k),

   with H_k = z_{k+1} − z_{k−1} (the top slab uses 2 (z_1 − z_0)),
   H_ref,k the spacing at t_o,c (the rest state before the release), and
   g_eff,k = g − (1/(ρ c_k)) ∂p/∂z, once the decompaction front has passed it: the grain
   skeleton holds a slab (v = 0) until t_o,c + (L − z_k)/v_df, v_df = ``front_speed_m_s``
   (SPEC §7: in a short section the front runs at the skeleton's speed, ≈ 5 m/s at
   E = 1e7 Pa); a held slab has a = 0 while its deficit opens. The closure's own response
   to the piston is slower than that front and sharp: its deficit falls by ×3–10 per slab
   ahead of the flow, so merging slabs in pairs does not preserve J on this column (a
   resolution limit the stability table is there to show). The air is imposed, not solved:
   the outlet pressure
   p_out(t) = p₀ − Δp_c while the outlet is open (a suction whose amplitude Δp_c varies from
   cycle to cycle, so the drive g_eff varies) relaxes to p₀ over ``suction_length_m`` above
   the outlet, p = p₀ + (p_out − p₀) exp(−(L − z)/ℓ), plus the Darcy gradient of grains
   slipping through air that moves with the outlet flow (SPEC §4.3 with q_a = (1 − c) V_out):
   ∂p/∂z += (η_a/K)(1 − c)(v − V_out). Without that drag the closure alone amplifies
   without bound (the upper slabs, whose deficit the lower ones have opened, outrun them); with it a
   slab saturates at v − V_out ≈ ρ c g_eff K/(η_a (1 − c)), a few cm/s, as in the DEM.
   (``deficit_power`` n ≠ 1 replaces J d by J d₀ (d/d₀)ⁿ: a closure of another form, for
   testing that the estimator shows a wrong form. ``deficit_length_m`` ℓ > 0 replaces each
   slab's deficit by its exp(−|Δz|/ℓ)-weighted average over the inner slabs: a non-local
   closure, for testing :func:`validation.closure.locality_profile`.)
2. **Closure not obeyed.** A slab leaves the closure when its speed stops growing (a ≤ 0 once
   it moves), or for every slab at the cycle's take-over time t_o,c + τ_c (the outlet takes
   over before the speed peaks). It then runs one of the two regimes the DEM shows that the
   closure does not describe, alternating by cycle: **outlet-limited** (a slab faster than
   the outlet slows to its speed over ``outlet_limit_time_s``, a slower one keeps its speed,
   a = 0, while the piston keeps pulling, so c_max − c grows at a ≈ 0) or **stick-slip**
   (v = v_s (1 − A sin(2π (t − t_s)/T_ss)), a stall-and-surge oscillation).
3. **Blockage.** At t_o,c + ``open_s`` the outlet closes (the piston stops) and a blockage front
   runs up at ``blockage_speed_m_s``: a slab it passes decelerates, a = −v/τ_b, to rest. The
   bed then rests until the next cycle.

Integration: symplectic Euler at ``integration_step_s`` (the closure's fastest time,
√(h/(J g c)) ≈ 0.4 ms for 0.5 mm slabs, and the Darcy and blockage times, ≳ 0.15 ms, are
resolved by ≳ 40 steps; the recorded velocity is v at the recorded time, half a step
behind the scheme's), recorded every
``sample_interval_s``. Slabs whose centroid passes the cone top (z > L) lose beads
(``slab_count`` drops) and are invalid from then on.

Noise (added to the record, not to the dynamics)
------------------------------------------------
A slab of N beads: its centroid depth is an average of N bead depths whose jitter about the
slab's motion (contact rearrangement, ≲ 10⁻² d ≈ 2 µm per bead) averages to ≈ 2 µm/√N
≈ 0.05–0.1 µm for N = 500–2000; its mean velocity averages the beads' fluctuations
(≈ 1–3 mm/s in a dense slow flow) to ≈ 0.03–0.1 mm/s. Defaults: σ_z = 0.1 µm,
σ_v = 0.1 mm/s, both AR(1) correlated over ``noise_correlation_time_s`` (the contact time
scale); the gradient and force get ``sigma_drive_fraction`` relative noise. The deficit noise is
then ≈ c σ_z √2/H ≈ 1e-4 (H ≈ 1 mm), ten times below the release deficits (1e-3–1e-2).
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from continuum.relations import GRAIN_DENSITY_KG_M3, GRAVITY_M_S2, P0_PA, TUBE_RADIUS_M
from continuum.validate import require_positive, require_range

from .slabs import Slabs

__all__ = ["SyntheticSlabParams", "synthetic_slabs", "cycle_schedule", "binned_fields"]


@dataclasses.dataclass(frozen=True)
class SyntheticSlabParams:
    """Parameters of the synthetic slab column (SI units; module docstring)."""

    section_length_m: float = 0.020
    n_slabs: int = 40
    j_closure: float = 450.0
    deficit_power: float = 1.0          # n ≠ 1: a = J d₀ (d/d₀)ⁿ g_eff, not the J closure
    deficit_scale: float = 0.005        # d₀
    deficit_length_m: float = 0.0       # ℓ > 0: the non-local closure (module docstring)
    c_ref: float = 0.60
    c_ref_spread: float = 0.004         # std of the frozen slab-to-slab packing structure
    n_cycles: int = 10
    first_open_s: float = 1.0e-3
    period_s: float = 6.0e-3
    open_s: float = 3.0e-3              # outlet open time per cycle
    outlet_speed_m_s: float = 0.02
    outlet_ramp_s: float = 0.3e-3
    front_speed_m_s: float = 5.0        # the skeleton's decompaction front; 0 → none
    suction_min_pa: float = 0.0         # Δp_c spans [min, max] over the cycles
    suction_max_pa: float = 400.0
    suction_length_m: float = 0.008
    darcy_resistance_pa_s_m2: float = 3.0e6   # η_a/K: K ≈ 6e-12 m²
    takeover_min_s: float = 1.2e-3      # τ_c spans [min, max] over the cycles
    takeover_max_s: float = 2.2e-3
    outlet_limit_time_s: float = 0.2e-3   # a slab faster than the outlet slows to it so fast
    stick_slip_amplitude: float = 0.5
    stick_slip_period_s: float = 0.8e-3
    blockage_speed_m_s: float = 25.0
    blockage_time_s: float = 0.15e-3    # τ_b
    tail_s: float = 1.0e-3
    integration_step_s: float = 4.0e-6
    sample_interval_s: float = 20.0e-6
    grain_density_kg_m3: float = GRAIN_DENSITY_KG_M3
    tube_radius_m: float = TUBE_RADIUS_M
    p0_pa: float = P0_PA
    sigma_depth_m: float = 1.0e-7
    sigma_velocity_m_s: float = 1.0e-4
    sigma_drive_fraction: float = 0.01
    noise_correlation_time_s: float = 40.0e-6
    structure_seed: int = 1             # the frozen packing structure and cycle order
    seed: int = 0                       # the noise

    def __post_init__(self):
        for name in ("section_length_m", "j_closure", "period_s", "open_s", "outlet_speed_m_s",
                     "outlet_ramp_s", "suction_length_m", "stick_slip_period_s",
                     "blockage_speed_m_s", "blockage_time_s", "outlet_limit_time_s",
                     "integration_step_s", "sample_interval_s", "darcy_resistance_pa_s_m2",
                     "grain_density_kg_m3", "tube_radius_m", "p0_pa",
                     "takeover_min_s", "tail_s"):
            require_positive(name, getattr(self, name))
        require_range("n_slabs", self.n_slabs, 5, 10_000)
        require_range("front_speed_m_s", self.front_speed_m_s, 0.0, None)
        require_range("deficit_power", self.deficit_power, 0.25, 4.0)
        require_positive("deficit_scale", self.deficit_scale)
        require_range("deficit_length_m", self.deficit_length_m, 0.0, 10.0)
        require_range("n_cycles", self.n_cycles, 1, 1000)
        require_range("c_ref", self.c_ref, 0.3, 0.74)
        require_range("c_ref_spread", self.c_ref_spread, 0.0, 0.05)
        require_range("open_s", self.open_s, 0.0, self.period_s, lo_open=True, hi_open=True)
        require_range("takeover_max_s", self.takeover_max_s, self.takeover_min_s, self.open_s)
        require_range("suction_max_pa", self.suction_max_pa, self.suction_min_pa, None)
        require_range("stick_slip_amplitude", self.stick_slip_amplitude, 0.0, 0.95)
        require_range("sample_interval_s", self.sample_interval_s, self.integration_step_s,
                      None)
        for name in ("sigma_depth_m", "sigma_velocity_m_s", "sigma_drive_fraction",
                     "noise_correlation_time_s", "first_open_s"):
            require_range(name, getattr(self, name), 0.0, None)

    @property
    def slab_thickness_m(self) -> float:
        return self.section_length_m / self.n_slabs


def cycle_schedule(params: SyntheticSlabParams) -> dict:
    """Per cycle: opening time, suction Δp (Pa), take-over delay τ (s) and regime after it."""
    n = params.n_cycles
    rng = np.random.default_rng(params.structure_seed + 7919)
    frac = (np.arange(n) + 0.5) / n
    suction = params.suction_min_pa + (params.suction_max_pa - params.suction_min_pa) \
        * rng.permutation(frac)
    takeover = params.takeover_min_s + (params.takeover_max_s - params.takeover_min_s) \
        * rng.permutation(frac)
    return {"open_s": params.first_open_s + params.period_s * np.arange(n),
            "suction_pa": suction, "takeover_s": takeover,
            "regime": np.array(["outlet-limited" if k % 2 == 0 else "stick-slip"
                                for k in range(n)])}


def _outlet_state(params, sched, t):
    """Cycle index, time since its opening, piston speed and outlet pressure at time t."""
    k = int(np.clip(np.floor((t - params.first_open_s) / params.period_s), -1,
                    params.n_cycles - 1))
    if k < 0:
        return k, -1.0, 0.0, params.p0_pa
    tau = t - sched["open_s"][k]
    if tau < params.open_s:
        speed = params.outlet_speed_m_s * min(1.0, tau / params.outlet_ramp_s)
        return k, tau, speed, params.p0_pa - sched["suction_pa"][k]
    return k, tau, 0.0, params.p0_pa


@functools.lru_cache(maxsize=8)
def _integrate(params: SyntheticSlabParams):
    """The noise-free record: t, z, v, a, ∂p/∂z, c, p_out, count, truth masks."""
    p = params
    ns, L, h0 = p.n_slabs, p.section_length_m, p.slab_thickness_m
    g, rho, J = GRAVITY_M_S2, p.grain_density_kg_m3, p.j_closure
    rng = np.random.default_rng(p.structure_seed)
    c_ref = p.c_ref + p.c_ref_spread * rng.standard_normal(ns)
    # equal grain volume per slab: thickness ∝ 1/c_ref
    thick = h0 * (p.c_ref / c_ref)
    thick *= L / thick.sum()
    edges = np.concatenate([[0.0], np.cumsum(thick)])
    z = 0.5 * (edges[:-1] + edges[1:])
    v = np.zeros(ns)
    sched = cycle_schedule(p)
    t_end = sched["open_s"][-1] + p.period_s + p.tail_s
    dt = p.integration_step_s
    every = max(1, int(round(p.sample_interval_s / dt)))
    n_steps = int(math.ceil(t_end / dt))
    n_rec = n_steps // every + 1
    rec = {k: np.zeros((n_rec, ns)) for k in ("z", "v", "a", "pz", "c", "in_closure")}
    rec_t = np.zeros(n_rec)
    rec_pout = np.zeros(n_rec)
    mode = np.zeros(ns, dtype=np.int64)    # 0 closure (rest included), 1 outlet-limited,
    #                                        2 stick-slip, 3 blockage, 4 held by the skeleton
    switch_t = np.zeros(ns)
    switch_v = np.zeros(ns)
    h_ref = None
    cycle = -2

    def spacing(z):
        hh = np.empty(ns)
        hh[1:-1] = z[2:] - z[:-2]
        hh[0] = 2.0 * (z[1] - z[0])
        hh[-1] = 2.0 * (z[-1] - z[-2])
        return hh

    h_ref = spacing(z)
    r = 0
    for step in range(n_steps + 1):
        t = step * dt
        k, tau, v_piston, p_out = _outlet_state(p, sched, t)
        if k != cycle and tau >= 0.0:          # a new opening: rest reference, closure mode
            cycle = k
            h_ref = spacing(z)
            mode[:] = 4 if p.front_speed_m_s > 0 else 0
            v[:] = 0.0
        hh = spacing(z)
        c = c_ref * h_ref / hh
        deficit = c_ref - c
        pz = (p_out - p.p0_pa) / p.suction_length_m * np.exp(-(L - z) / p.suction_length_m) \
            + p.darcy_resistance_pa_s_m2 * (1.0 - c) * (v - v_piston)
        g_eff = g - pz / (rho * c)
        if p.deficit_length_m > 0:
            # the average over the inner slabs still in the tube, with both neighbours:
            # the slabs the estimator can use
            inner = np.zeros(ns, dtype=bool)
            inner[1:-1] = z[2:] <= L
            wgt = np.exp(-np.abs(z[:, None] - z[None, inner]) / p.deficit_length_m)
            deficit = wgt @ deficit[inner] / wgt.sum(axis=1)
        if p.deficit_power == 1.0:
            a = J * deficit * g_eff
        else:       # a closure of another form: J d₀ (d/d₀)^n g_eff
            a = J * p.deficit_scale * np.sign(deficit) * np.abs(deficit / p.deficit_scale) \
                ** p.deficit_power * g_eff
        if k >= 0 and p.front_speed_m_s > 0:
            # the skeleton's decompaction front releases the slabs it has passed
            freed = (mode == 4) & (tau >= (L - z) / p.front_speed_m_s)
            late = tau >= sched["takeover_s"][k]
            mode[freed & ~late] = 0
            mode[freed & late] = 1 if sched["regime"][k] == "outlet-limited" else 2
            switch_t[freed & late] = t
            switch_v[freed & late] = 0.0
        if k >= 0 and tau < p.open_s:
            # leave the closure: speed stops growing, or the outlet takes over
            stop = (mode == 0) & (((v > 1e-4) & (a <= 0.0)) | (tau >= sched["takeover_s"][k]))
            if np.any(stop):
                mode[stop] = 1 if sched["regime"][k] == "outlet-limited" else 2
                switch_t[stop] = t
                switch_v[stop] = v[stop]
        elif k >= 0:
            # blockage front from the outlet up
            passed = (mode != 3) & (mode != 4) & (t >= sched["open_s"][k] + p.open_s
                                    + (L - z) / p.blockage_speed_m_s)
            mode[passed] = 3
        a = np.where(mode == 1, np.minimum(0.0, (v_piston - v) / p.outlet_limit_time_s), a)
        w_ss = 2.0 * math.pi / p.stick_slip_period_s
        a = np.where(mode == 2, -switch_v * p.stick_slip_amplitude * w_ss
                     * np.cos(w_ss * (t - switch_t)), a)
        a = np.where(mode == 3, -v / p.blockage_time_s, a)
        a = np.where(mode == 4, 0.0, a)
        a[-1] = 0.0                       # the piston: its speed is prescribed below
        if step % every == 0 and r < n_rec:
            rec_t[r] = t
            # symplectic Euler's v_n leads z_n by half a step: record v at t_n
            rec["z"][r], rec["v"][r], rec["a"][r] = z, v + 0.5 * a * dt, a
            rec["pz"][r], rec["c"][r] = pz, c
            rec["in_closure"][r] = (mode == 0) & (k >= 0) & (tau < p.open_s) & (v > 0)
            rec_pout[r] = p_out
            r += 1
        v = v + a * dt
        v = np.where((mode == 3) & (v < 1e-7), 0.0, v)
        v[-1] = v_piston
        z = z + v * dt
        if np.any(np.diff(z) <= 0):
            raise RuntimeError(f"synthetic slabs crossed at t = {t:.6g} s (v max "
                               f"{v.max():.3g} m/s): reduce the step or the speeds")
    n = r
    out = {k: x[:n] for k, x in rec.items()}
    out.update(t=rec_t[:n], p_out=rec_pout[:n], c_ref=c_ref, thick=thick, sched=sched)
    return out


def _ar1(rng, shape, sigma, corr_samples):
    if sigma == 0.0:
        return np.zeros(shape)
    white = rng.standard_normal(shape)
    if corr_samples <= 0.0:
        return sigma * white
    r = math.exp(-1.0 / corr_samples)
    s = math.sqrt(1.0 - r * r)
    out = np.empty(shape)
    out[0] = white[0]
    for i in range(1, shape[0]):
        out[i] = r * out[i - 1] + s * white[i]
    return sigma * out


def synthetic_slabs(params: SyntheticSlabParams | None = None, **overrides) -> Slabs:
    """The slab column of the module docstring as a :class:`~validation.slabs.Slabs`.

    The noise-free integration is cached per parameter set (all but the noise seed), so many
    noise seeds of one column cost one integration. ``extra`` holds the truth:
    ``synthetic_j_closure``, ``synthetic_in_closure`` (nt, ns) — the samples where the
    closure holds — and ``synthetic_acceleration_m_s2`` (nt, ns).
    """
    params = params or SyntheticSlabParams()
    if overrides:
        params = dataclasses.replace(params, **overrides)
    base = _integrate(dataclasses.replace(params, seed=0))
    p = params
    rng = np.random.default_rng(p.seed)
    t, z, v, pz, c = base["t"], base["z"], base["v"], base["pz"], base["c"]
    shape = z.shape
    corr = p.noise_correlation_time_s / p.sample_interval_s
    z_n = z + _ar1(rng, shape, p.sigma_depth_m, corr)
    v_n = v + _ar1(rng, shape, p.sigma_velocity_m_s, corr)
    pz_n = pz * (1.0 + p.sigma_drive_fraction * rng.standard_normal(shape))
    area = math.pi * p.tube_radius_m ** 2
    grain_volume = base["c_ref"] * base["thick"] * area
    mass = p.grain_density_kg_m3 * grain_volume
    # the air force on the beads: −∂p/∂z per unit tube volume over the slab's tube volume
    force = -pz * (grain_volume[None, :] / c)
    force_n = force * (1.0 + p.sigma_drive_fraction * rng.standard_normal(shape))
    bead_volume = math.pi / 6.0 * 175e-6 ** 3
    n_beads = np.round(grain_volume / bead_volume).astype(np.int64)
    count = np.where(z < p.section_length_m, n_beads[None, :], n_beads[None, :] - 1)
    count = np.where(np.maximum.accumulate(count < n_beads[None, :], axis=0),
                     n_beads[None, :] - 1, n_beads[None, :])
    sched = base["sched"]
    extra = {"synthetic_j_closure": np.float64(p.j_closure),
             "synthetic_in_closure": base["in_closure"].astype(bool),
             "synthetic_acceleration_m_s2": base["a"],
             "synthetic_cycle_open_s": sched["open_s"],
             "synthetic_cycle_suction_pa": sched["suction_pa"]}
    return Slabs(time_s=t, depth_m=z_n, velocity_m_s=v_n, air_force_n=force_n,
                 pressure_gradient_pa_m=pz_n, count=count, mass_kg=mass,
                 volume_m3=grain_volume, reference_depth_m=z[0],
                 reference_fraction=base["c_ref"], outlet_pressure_pa=base["p_out"],
                 outlet_open_time_s=float(sched["open_s"][0]),
                 outlet_close_time_s=float(sched["open_s"][0] + p.open_s),
                 tag_time_s=float(t[0]), p0_pa=p.p0_pa, tube_radius_m=p.tube_radius_m,
                 grain_density_kg_m3=p.grain_density_kg_m3, section_length_m=p.section_length_m,
                 gravity_m_s2=GRAVITY_M_S2, extra=extra)


def binned_fields(slabs: Slabs, bin_width_m: float = 0.5e-3):
    """The Eulerian view of a slab record: fixed bins of c, v, p (a ``Fields``).

    Each slab's grain volume is spread uniformly between the midpoints to its neighbours'
    centroids; c is the grain volume in a bin over the bin's tube volume, v the
    grain-volume-weighted slab velocity, and p is ∂p/∂z (interpolated from the centroids)
    integrated down from p₀ at the top. This is what a binned run file would hold for the
    same motion, so the pooled Eulerian regression can be run on the same data.
    """
    from continuum.fields import Fields
    L = slabs.section_length_m
    nz = int(round(L / bin_width_m))
    edges = np.linspace(0.0, L, nz + 1)
    z = slabs.depth_m
    mid = 0.5 * (z[:, 1:] + z[:, :-1])
    lo = np.concatenate([2 * z[:, :1] - mid[:, :1], mid], axis=1)
    hi = np.concatenate([mid, 2 * z[:, -1:] - mid[:, -1:]], axis=1)
    dens = slabs.volume_m3[None, :] / (hi - lo)                      # grain volume per m
    ov = np.clip(np.minimum(hi[:, :, None], edges[None, None, 1:])
                 - np.maximum(lo[:, :, None], edges[None, None, :-1]), 0.0, None)
    vol = ov * dens[:, :, None]                                      # (nt, ns, nz)
    area = math.pi * slabs.tube_radius_m ** 2
    grain = vol.sum(axis=1)
    c = grain / (area * np.diff(edges)[None, :])
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(grain > 0, (vol * slabs.velocity_m_s[:, :, None]).sum(axis=1) / grain,
                     0.0)
    centres = 0.5 * (edges[1:] + edges[:-1])
    pz = np.array([np.interp(centres, z[i], slabs.pressure_gradient_pa_m[i])
                   for i in range(slabs.nt)])
    p = slabs.p0_pa + np.concatenate(
        [0.5 * pz[:, :1] * centres[0],
         0.5 * pz[:, :1] * centres[0] + np.cumsum(0.5 * (pz[:, 1:] + pz[:, :-1])
                                                  * np.diff(centres)[None, :], axis=1)],
        axis=1)
    return Fields(time_s=slabs.time_s, z_m=centres, particle_fraction=np.clip(c, 0.0, 1.0),
                  grain_velocity_m_s=v, pressure_pa=p, probe_z_m=np.array([0.5 * L]),
                  outlet_open_time_s=slabs.outlet_open_time_s, bin_width_m=L / nz,
                  p0_pa=slabs.p0_pa, tube_radius_m=slabs.tube_radius_m,
                  grain_density_kg_m3=slabs.grain_density_kg_m3, section_length_m=L,
                  outlet_z_m=L, summary={"engine": "binned synthetic slabs"})
