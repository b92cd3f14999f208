"""Janssen screening in a settled column (SPEC §4.9): λ = R / (2 μ_w K_J).

Measured two ways: (1) the **base load against column height** — one settled bed per height,
the tube wall then slid upward past the plugged column (``protocol.wall_shear_m_s``) so the
wall friction is fully mobilised as Janssen assumes (a poured, gravity-settled bed carries
≈ its full weight, or more, on the base: its friction is not mobilised, measured); fit
F(H) = ρ_b g π R² λ (1 − exp(−H/λ)) (:func:`fit_janssen_base_loads`); (2) the slab stress
profile of one bed (:class:`StressProfileHook`, noisier).

Janssen's slice balance for a column of bulk density ρ_b = φ ρ in a tube of radius R with
fully mobilised wall friction μ_w and stress ratio K_J = σ_rr / σ_zz gives the mean vertical
stress at depth h below the free surface

    σ_zz(h) = ρ_b g λ (1 − exp(−h/λ)),   λ = R / (2 μ_w K_J),

so the load a base at depth h would carry, π R² σ_zz(h), saturates at ρ_b g λ π R² once
h ≫ λ. One settled bed gives the whole curve: the mean σ_zz in horizontal slabs is, by the
same slice argument, the load a base at that depth carries per unit area. It is measured
from LIGGGHTS' ``compute stress/atom`` (contact virial, summed over the beads whose centres
are in the slab, divided by the slab volume); the bottom value is cross-checked against
the force the beads exert on the cone/plug meshes.

:class:`StressProfileHook` is a :class:`dem.hooks.StepHook` active in the ``static`` stage;
:func:`fit_janssen` is the pure kernel.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import curve_fit

from continuum.relations import GRAVITY_M_S2

__all__ = ["janssen_stress_pa", "fit_janssen", "slab_stress_profile", "StressProfileHook",
           "apparent_mass_ratio", "janssen_length_from_ratio", "fit_janssen_base_loads"]


def apparent_mass_ratio(column_m, length_m):
    """Base load / weight of a Janssen column of height H: (λ/H)(1 − exp(−H/λ))."""
    H = np.asarray(column_m, float)
    return length_m / H * (1.0 - np.exp(-H / length_m))


def janssen_length_from_ratio(ratio: float, column_m: float) -> float:
    """λ (m) that gives apparent-mass ratio ``ratio`` (0 < ratio < 1) for a column of height H."""
    from scipy.optimize import brentq

    if not 0.0 < ratio < 1.0:
        return float("inf") if ratio >= 1.0 else 0.0
    return float(brentq(lambda lam: apparent_mass_ratio(column_m, lam) - ratio, 1e-4 * column_m,
                        1e4 * column_m))


def fit_janssen_base_loads(column_m, base_load_n, bulk_density_kg_m3, tube_radius_m, g=GRAVITY_M_S2):
    """Least-squares λ (m) of F(H) = ρ_b g π R² λ (1 − exp(−H/λ)) to base loads (N) vs H (m)."""
    H = np.asarray(column_m, float)
    F = np.asarray(base_load_n, float)
    # fit in units of the tallest column and its weight: O(1) numbers for the optimiser
    h_ref = float(H.max())
    x = H / h_ref
    y = F / (bulk_density_kg_m3 * g * math.pi * tube_radius_m ** 2 * h_ref)
    popt, _ = curve_fit(lambda xx, lam: lam * (1 - np.exp(-xx / lam)), x, y, p0=[0.5],
                        bounds=(1e-4, 1e4), xtol=1e-12, ftol=1e-12)
    return float(popt[0]) * h_ref


def janssen_stress_pa(depth_m, bulk_density_kg_m3: float, length_m: float, g: float = GRAVITY_M_S2):
    """σ_zz(h) = ρ_b g λ (1 − exp(−h/λ)), Pa."""
    h = np.asarray(depth_m, float)
    return bulk_density_kg_m3 * g * length_m * (1.0 - np.exp(-h / length_m))


def fit_janssen(depth_m, sigma_zz_pa, bulk_density_kg_m3: float, g: float = GRAVITY_M_S2) -> float:
    """Least-squares λ (m) of :func:`janssen_stress_pa` with ρ_b fixed. Shapes (n,), (n,)."""
    depth_m = np.asarray(depth_m, float)
    sigma_zz_pa = np.asarray(sigma_zz_pa, float)
    h_ref = float(depth_m.max())
    x = depth_m / h_ref
    y = sigma_zz_pa / (bulk_density_kg_m3 * g * h_ref)
    popt, _ = curve_fit(lambda xx, lam: lam * (1 - np.exp(-xx / lam)), x, y, p0=[0.5],
                        bounds=(1e-4, 1e4), xtol=1e-12, ftol=1e-12)
    return float(popt[0]) * h_ref


def slab_stress_profile(z_m, stress_atom, z_lo_m: float, z_hi_m: float, n_slabs: int,
                        tube_radius_m: float):
    """Mean stress components in horizontal slabs, Pa (compression positive).

    ``stress_atom``: (n, 6) LIGGGHTS stress/atom (xx, yy, zz, xy, xz, yz) in Pa·m³, which is
    minus the per-atom virial (so compression is negative there). Returns slab centres (m),
    σ_zz and σ_rr ≈ (σ_xx + σ_yy)/2, each (n_slabs,).
    """
    z = np.asarray(z_m, float)
    s = np.asarray(stress_atom, float)
    edges = np.linspace(z_lo_m, z_hi_m, n_slabs + 1)
    volume = math.pi * tube_radius_m ** 2 * (edges[1] - edges[0])
    idx = np.clip(np.searchsorted(edges, z, side="right") - 1, -1, n_slabs)
    inside = (idx >= 0) & (idx < n_slabs)
    szz = -np.bincount(idx[inside], weights=s[inside, 2], minlength=n_slabs) / volume
    srr = -0.5 * np.bincount(idx[inside], weights=s[inside, 0] + s[inside, 1], minlength=n_slabs) / volume
    return 0.5 * (edges[1:] + edges[:-1]), szz, srr


class StressProfileHook:
    """Records the slab stress profile of the plugged, settled bed (stage ``static``).

    ``finish`` returns the profile, the Janssen fit λ, K_J = R/(2 μ_w λ) and the wall
    friction used, for summary.json.
    """

    name = "janssen"
    stages = {"static"}

    def __init__(self, section_config, slab_m: float | None = None):
        self.cfg = section_config
        # sampled once, at the end of the static stage
        self.interval_steps = max(1, int(round(section_config.protocol.static_s / section_config.timestep_s)))
        self.slab_m = slab_m or 2.0 * section_config.material.mean_diameter_m
        self.result = {}

    def commands(self):
        return ["compute granpipe_sa all stress/atom",
                "compute granpipe_szz all reduce sum c_granpipe_sa[3]",
                # the reduce in thermo makes LIGGGHTS tally the per-atom virial on thermo steps,
                # which include the last step of every run
                "thermo_style custom step time atoms c_ke v_vrms v_base_load_n c_granpipe_szz"]

    def start(self, engine, time_s, run_dir):
        self.engine = engine

    def after_steps(self, engine, step, time_s):
        self._measure(engine)

    def _measure(self, engine):
        from dem.deck import section_layout
        from dem.run import _gather, column_top_m

        ids, (x, r, s) = _gather(engine, [engine.positions(), engine.radii(),
                                          engine.compute_peratom("granpipe_sa", 6)])
        lay = section_layout(self.cfg)
        top = column_top_m(x[:, 2], r, lay.tube_radius_m, lay.z_box_bottom_m)
        d = 2 * float(r.mean())
        z_lo = lay.z_cone_top_m + d                     # keep clear of the base layer
        z_hi = top - d
        n_slabs = max(3, int((z_hi - z_lo) / self.slab_m))
        zc, szz, srr = slab_stress_profile(x[:, 2], s, z_lo, z_hi, n_slabs, lay.tube_radius_m)
        from dem.run import packing_fraction_slab
        phi = packing_fraction_slab(x[:, 2], r, z_lo, z_hi, lay.tube_radius_m)
        rho_b = phi * self.cfg.material.density_kg_m3
        depth = top - zc
        lam = fit_janssen(depth, szz, rho_b)
        mu_w = self.cfg.material.friction_wall
        self.result = {
            "depth_m": depth.tolist(), "sigma_zz_pa": szz.tolist(), "sigma_rr_pa": srr.tolist(),
            "bulk_density_kg_m3": rho_b, "column_top_m": top,
            "janssen_length_m": lam, "friction_wall": mu_w,
            "K_janssen": lay.tube_radius_m / (2 * mu_w * lam),
            "hydrostatic_bottom_pa": rho_b * GRAVITY_M_S2 * float(depth.max()),
            "stress_ratio_rr_zz_deep": float(np.median(srr[depth > depth.max() / 2] /
                                                       szz[depth > depth.max() / 2])),
        }

    def finish(self, run_dir):
        return self.result
