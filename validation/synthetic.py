"""Synthetic fields with a KNOWN J and KNOWN front speeds, by construction (no solver error).

Used to test that validation/ recovers what it claims to measure (SPEC §4.1, §4.8, §4.10).

Construction (exact, SPEC §3 convention: z down from the section top, v down positive)
-------------------------------------------------------------------------------------
One flow cycle. The outlet opens at t₀; a decompaction front leaves the outlet z = L and runs
up at |v_df|: z_df(t) = L − v_df (t − t₀). At t₁ a blockage front leaves the outlet and runs
up at |v_bf| > |v_df|: z_bf(t) = L − v_bf (t − t₁) (a *virtual* line below the outlet
before t₁). Grains flow between the two lines and are static (c = c_max, v = 0) elsewhere.

Grain volume is conserved exactly by writing c and q = c v through a stream function Φ with
c = c_max − ∂Φ/∂z and q = ∂Φ/∂t (then ∂c/∂t + ∂q/∂z = 0 identically). Φ = 0 above the
decompaction front, Φ = Φ_B (constant) below the blockage front, and in between

    Φ = Φ_B σ,   σ = (z − z_df)/Δ,   Δ(t) = z_bf − z_df,

so the deficit d = c_max − c = Φ_B/Δ(t) is uniform in z (it grows as the flowing region
shortens) and q = d (v_df + σ W), W = v_bf − v_df. Both fronts are shocks whose jump conditions
hold exactly: q = v_df d at the decompaction front and q⁺ = v_bf (c_max − c⁺) at the blockage
front, i.e. |v_bf| = v⁺ c⁺/(c_max − c⁺) (SPEC §4.8).

The material acceleration is then exactly a = ∂v/∂t + v ∂v/∂z = 2 W c_max q/(Δ c²), and the
pressure is chosen so that the J closure (SPEC §4.10) holds exactly in the flowing region:
∂p/∂z = ρ c (g − a/(J d)); integrating from p₀ at the decompaction front,

    p − p₀ = ρ c g Δ σ − (2 ρ W c_max/(J c)) (v_df σ + W σ²/2).

Below the blockage front the pressure relaxes to p₀ over a length ``relax_length_m``
(continuous p, jump in ∂p/∂z, as in SPEC §5). The cycle repeats every ``period_s``.

Noise
-----
Gaussian noise is added per (sample, bin), optionally with an AR(1) time correlation. The
default c noise, 1e-3, is the level of real bin noise: the capacitance probe of SPEC §1 reads
δc ≈ 1e-3 over a 2 mm slice; for a DEM bin of a few bead diameters (h ≈ 0.5–1 mm, 3–6 d) in the
3 mm tube (7.1 mm² cross-section, ≈ 225 beads/mm³) about n·A·2a ≈ 280 beads straddle each bin
face; their cut volumes fluctuate by ≈ 0.3 v_b each, giving δc ≈ √560·0.3·v_b/(A h) ≈ 3e-3 at
h = 0.5 mm for *uncorrelated* positions and less for a dense packing, whose cut fractions
change only when grains move by ~d (so the noise is also strongly correlated in time). White
noise at 1e-3 per sample is therefore the harsh end for time derivatives; the default velocity
and pressure noises (1e-3 m/s, 1 Pa) are of the same relative size.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from continuum.fields import Fields
from continuum.relations import GRAIN_DENSITY_KG_M3, GRAVITY_M_S2, P0_PA, TUBE_RADIUS_M
from continuum.validate import require_positive, require_range

__all__ = ["SyntheticParams", "synthetic_fields", "synthetic_truth", "exact_acceleration"]


@dataclasses.dataclass(frozen=True)
class SyntheticParams:
    """Parameters of the constructed flow cycle (SI units).

    Defaults describe a 20 mm section sampled like a DEM run (10 steps of 1.28 µs), with
    fronts at the bare-skeleton decompaction speed of SPEC §7 and a blockage speed in the
    paper's range.
    """

    section_length_m: float = 0.020
    bin_width_m: float = 0.5e-3
    sample_interval_s: float = 12.8e-6
    outlet_open_time_s: float = 1.0e-3
    decompaction_speed_m_s: float = 5.4     # |v_df|
    blockage_speed_m_s: float = 25.0        # |v_bf|, must exceed |v_df|
    flow_time_at_outlet_s: float = 6.0e-3   # t₁ − t₀
    max_deficit: float = 0.008              # c_max − c when the blockage front leaves the top
    j_closure: float = 450.0
    c_max: float = 0.60
    relax_length_m: float = 3.0e-3
    period_s: float = 10.0e-3
    n_cycles: int = 1
    tail_s: float = 2.0e-3                  # static time recorded after the last cycle
    p0_pa: float = P0_PA
    grain_density_kg_m3: float = GRAIN_DENSITY_KG_M3
    tube_radius_m: float = TUBE_RADIUS_M
    sigma_c: float = 0.0
    sigma_v_m_s: float = 0.0
    sigma_p_pa: float = 0.0
    noise_correlation_time_s: float = 0.0   # 0 → white noise
    seed: int = 0

    def __post_init__(self):
        for name in ("section_length_m", "bin_width_m", "sample_interval_s",
                     "decompaction_speed_m_s", "blockage_speed_m_s", "flow_time_at_outlet_s",
                     "relax_length_m", "period_s", "p0_pa", "grain_density_kg_m3",
                     "tube_radius_m", "tail_s"):
            require_positive(name, getattr(self, name))
        require_range("outlet_open_time_s", self.outlet_open_time_s, 0.0, None)
        require_range("blockage_speed_m_s", self.blockage_speed_m_s,
                      self.decompaction_speed_m_s, None, lo_open=True)
        require_range("c_max", self.c_max, 0.3, 0.74)
        require_range("max_deficit", self.max_deficit, 0.0, 0.1, lo_open=True)
        require_range("j_closure", self.j_closure, 0.0, None, lo_open=True)
        require_range("n_cycles", self.n_cycles, 1, 100)
        for name in ("sigma_c", "sigma_v_m_s", "sigma_p_pa", "noise_correlation_time_s"):
            require_range(name, getattr(self, name), 0.0, None)
        require_range("bin_width_m", self.bin_width_m, 0.0, self.section_length_m / 5.0,
                      lo_open=True)
        # The fronts must not meet inside the section: t₁ − t₀ > L (1/v_df − 1/v_bf).
        min_flow = self.section_length_m * (1.0 / self.decompaction_speed_m_s
                                            - 1.0 / self.blockage_speed_m_s)
        require_range("flow_time_at_outlet_s", self.flow_time_at_outlet_s, min_flow, None,
                      lo_open=True)
        cycle = self.flow_time_at_outlet_s + self.section_length_m / self.blockage_speed_m_s
        require_range("period_s", self.period_s, cycle, None, lo_open=True)

    # derived quantities ---------------------------------------------------------------
    @property
    def blockage_start_offset_s(self) -> float:
        """t₁ − t₀, s."""
        return self.flow_time_at_outlet_s

    @property
    def phi_b(self) -> float:
        """Φ_B, m: grain volume per unit area removed during a cycle."""
        L, vdf, vbf = self.section_length_m, self.decompaction_speed_m_s, self.blockage_speed_m_s
        t_exit = self.flow_time_at_outlet_s + L / vbf          # bf front reaches z = 0
        delta_exit = vdf * t_exit - L                          # Δ then
        return self.max_deficit * delta_exit


def _cycle_fields(p: SyntheticParams, tau, z):
    """Exact c, v, p, a on a grid of local times τ = t − t₀ (nt,1) and z (1,nz)."""
    L, vdf, vbf = p.section_length_m, p.decompaction_speed_m_s, p.blockage_speed_m_s
    W = vbf - vdf
    rho, g, cmax, J = p.grain_density_kg_m3, GRAVITY_M_S2, p.c_max, p.j_closure
    t1 = p.blockage_start_offset_s
    z_df = L - vdf * tau
    z_bf = L - vbf * (tau - t1)
    delta = z_bf - z_df
    started = tau >= 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        delta_safe = np.where(delta > 0, delta, np.inf)
        sigma = (z - z_df) / delta_safe
        d = p.phi_b / delta_safe
        flowing = started & (delta > 0) & (z > z_df) & (z < z_bf)
        c_flow = cmax - d
        q = d * (vdf + sigma * W)
        v_flow = q / c_flow
        a_flow = 2.0 * W * cmax * q / (delta_safe * c_flow ** 2)
        dp_flow = rho * c_flow * g * delta_safe * sigma \
            - (2.0 * rho * W * cmax / (J * c_flow)) * (vdf * sigma + 0.5 * W * sigma ** 2)
        # pressure at the blockage front (σ = 1), then relaxation below it
        dp_front = rho * c_flow * g * delta_safe - (2.0 * rho * W * cmax / (J * c_flow)) \
            * (vdf + 0.5 * W)
    dp_front = np.where(started & (delta > 0), dp_front, 0.0)
    below = started & (z >= z_bf) & (tau >= t1)
    dp_below = dp_front * np.exp(-np.clip(z - z_bf, 0.0, None) / p.relax_length_m)
    # After the flowing region has vanished (fronts met, virtually above the top), relax at
    # the last front pressure: it is tiny by then (exp(-distance/relax_length)).
    shape = np.broadcast(tau, z).shape
    c = np.full(shape, cmax)
    v = np.zeros(shape)
    a = np.zeros(shape)
    dp = np.zeros(shape)
    c = np.where(flowing, c_flow, c)
    v = np.where(flowing, v_flow, v)
    a = np.where(flowing, a_flow, a)
    dp = np.where(flowing, dp_flow, np.where(below & ~flowing, dp_below, dp))
    return c, v, dp, a, flowing


def synthetic_truth(params: SyntheticParams) -> dict:
    """The values the analysis should recover from :func:`synthetic_fields` (SI units)."""
    return {
        "j_closure": params.j_closure,
        "c_max": params.c_max,
        "decompaction_speed_m_s": params.decompaction_speed_m_s,
        "blockage_speed_m_s": params.blockage_speed_m_s,
        "outlet_open_time_s": params.outlet_open_time_s,
        "cycle_onsets_s": [params.outlet_open_time_s + k * params.period_s
                           for k in range(params.n_cycles)],
    }


def _grids(params: SyntheticParams):
    L, h = params.section_length_m, params.bin_width_m
    nz = int(round(L / h))
    z = (np.arange(nz) + 0.5) * (L / nz)
    t_end = (params.outlet_open_time_s + (params.n_cycles - 1) * params.period_s
             + params.flow_time_at_outlet_s + L / params.blockage_speed_m_s + params.tail_s)
    nt = int(np.floor(t_end / params.sample_interval_s)) + 1
    t = np.arange(nt) * params.sample_interval_s
    return t, z


def _local_time(params: SyntheticParams, t):
    """Time since the onset of the current cycle (negative before the first)."""
    rel = t - params.outlet_open_time_s
    k = np.clip(np.floor(rel / params.period_s), 0, params.n_cycles - 1)
    return rel - k * params.period_s


def exact_acceleration(params: SyntheticParams):
    """Exact material acceleration a (nt, nz), m/s², and the flowing mask, on the sample grid."""
    t, z = _grids(params)
    _, _, _, a, flowing = _cycle_fields(params, _local_time(params, t)[:, None], z[None, :])
    return a, flowing


def _noise(rng, shape, sigma, corr_samples):
    if sigma == 0.0:
        return 0.0
    white = rng.standard_normal(shape)
    if corr_samples <= 0.0:
        return sigma * white
    # AR(1) in time with unit stationary variance: x_k = r x_{k-1} + √(1−r²) w_k.
    r = float(np.exp(-1.0 / corr_samples))
    out = np.empty(shape)
    out[0] = white[0]
    s = np.sqrt(1.0 - r * r)
    for k in range(1, shape[0]):           # loop over time samples only (vectorised over bins)
        out[k] = r * out[k - 1] + s * white[k]
    return sigma * out


def synthetic_fields(params: SyntheticParams | None = None, **overrides) -> Fields:
    """Build a :class:`~continuum.fields.Fields` from the exact construction plus noise.

    Parameters
    ----------
    params : SyntheticParams, optional
        Construction parameters; keyword ``overrides`` replace individual fields.

    Returns
    -------
    Fields
        With ``summary`` holding the truth (``summary["synthetic_truth"]``).
    """
    params = params or SyntheticParams()
    if overrides:
        params = dataclasses.replace(params, **overrides)
    t, z = _grids(params)
    c, v, dp, _, _ = _cycle_fields(params, _local_time(params, t)[:, None], z[None, :])
    rng = np.random.default_rng(params.seed)
    corr = params.noise_correlation_time_s / params.sample_interval_s
    c = c + _noise(rng, c.shape, params.sigma_c, corr)
    v = v + _noise(rng, v.shape, params.sigma_v_m_s, corr)
    p = params.p0_pa + dp + _noise(rng, dp.shape, params.sigma_p_pa, corr)
    L = params.section_length_m
    probe_z = np.array([0.2, 0.45, 0.7, 0.95]) * L   # the paper's sensors, scaled to the section
    summary = {"synthetic_truth": synthetic_truth(params),
               "synthetic_params": dataclasses.asdict(params),
               "engine": "synthetic construction (validation/synthetic.py)"}
    return Fields(time_s=t, z_m=z, particle_fraction=np.clip(c, 0.0, 1.0),
                  grain_velocity_m_s=v, pressure_pa=p, probe_z_m=probe_z,
                  outlet_open_time_s=params.outlet_open_time_s,
                  bin_width_m=L / z.size, p0_pa=params.p0_pa,
                  tube_radius_m=params.tube_radius_m,
                  grain_density_kg_m3=params.grain_density_kg_m3,
                  section_length_m=L, outlet_z_m=L, summary=summary)
