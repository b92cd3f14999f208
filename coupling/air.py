"""1D compressible Darcy air in the packing, implicit in time (SPEC §4 eqs. 2, 3, 5).

Equations (SPEC §3 convention: depth z downward from the top of the air column, downward
velocities positive; φ = 1 − c is the porosity):

    ∂(ρ_a φ)/∂t = −∂(ρ_a q_a)/∂z                       air mass (eq. 2)
    q_a = −(K/η_a) ∂p/∂z + φ v                           Darcy flux relative to the grains (eq. 3)
    p = p_ref (ρ_a/ρ_ref)^n                              n = γ (isentropic) or 1 (isothermal)
    K = s · (1 − c)³ d² / (180 c²)  or  K = s · K_fixed   (eq. 5, scale s: SPEC §7)

Linearised about a uniform state these give ∂p/∂t = D ∂²p/∂z² with D = n p K/(φ η_a) (eq. 4
with v = 0), which the tests check against the analytic diffusion of a bump.

Discretisation (finite volumes, bins of width h, cell-centred p, fluxes on faces):
- State is the air mass per unit tube cross-section in each bin, m_j = ρ_j φ_j h (kg/m²).
- Face mass flux F_f = −ρ̄_f (K_f/η_a)(p_f − p_{f−1})/h + w_f ρ_up, with ρ̄_f the mean of
  the two neighbours' densities, K_f the harmonic mean of their permeabilities (bins conduct in
  series), ρ_up the upwind density and w_f = (φ v)_f the air carried by the grains through the
  face. The coupled runs take w_f from the exact plane cuts of the beads (coupling/binning.py:
  π(r² − s²) v summed over the beads a face cuts), so the air the grains carry across a face is
  consistent with the change of the bins' porosity; otherwise it is the mean of the two bins. With ρ̄_f = (ρ_{f−1}+ρ_f)/2
  and isothermal air, F_f = −(K ρ_ref/(2 η p_ref h))(p_f² − p_{f−1}²): the steady discrete
  profile has p² exactly linear, as the continuous one does.
- Open end: a ghost pressure on the end face at distance h/2 (fixed p_end); closed end: F = 0.
- Bins of varying cross-section (a column carried through the outlet cone): with A_j/A the
  bin's mean area and A_f/A the face's, both relative to the tube's A = π R², the state stays
  the air mass per unit TUBE cross-section, m_j = ρ_j φ_j h A_j/A; a face's mass flux scales
  with its area, and two half-bins conduct in series through their own areas, so the same
  kernel runs on φ_j A_j/A, K_j A_j/A (the harmonic face mean of K A is the series conductance)
  and w_f A_f/A. The volume fluxes reported are per unit area of each face.
- Time: backward Euler. Given the new porosity, the predictor p* = p(m^n/(φ^{n+1} h)) already
  contains the compression of the air in each bin by the grains; Newton iterations (face
  densities frozen, upwind densities linearised) on the tridiagonal system
  m(p) − m^n + Δt (F_{j+1}(p) − F_j(p)) = 0 give p; the bin masses are then updated
  CONSERVATIVELY with those fluxes, m^{n+1} = m^n − Δt (F_{j+1} − F_j), and p = p(m^{n+1}).
  So Σ m_j changes only by the end fluxes (to round-off when both ends are closed), and the
  scheme is unconditionally stable for diffusion (an M-matrix at any h and Δt).

End pressures: an open end holds its fixed value; a closed end reports the wall pressure
extrapolated with the zero-flux gradient, so that the air force on the grains in the column
telescopes to exactly π R² (p_top_end − p_bottom_end) (coupling/forces.py).

Kernels are arrays and scalars in, arrays out, written in numba's nopython subset in
coupling/_kernels_air.py and run ahead-of-time compiled or with ``numba.njit(cache=True)``
(coupling/native.py: the coupled DEM worker then needs no numba); :class:`AirColumn` is the
thin stateful driver.
"""
from __future__ import annotations

import numpy as np

from continuum.relations import PARTICLE_FRACTION_CAP
from coupling import _kernels_air as _src
from coupling._kernels_air import CLOSED, OPEN
from coupling.native import kernel as _kernel

__all__ = ["AirColumn", "air_step", "face_gradients", "permeability_per_bin",
           "AIR_SPECIFIC_GAS_CONSTANT_J_KG_K", "REFERENCE_TEMPERATURE_K"]

AIR_SPECIFIC_GAS_CONSTANT_J_KG_K = 287.05   # dry air
REFERENCE_TEMPERATURE_K = 293.15            # 20 °C: sets ρ_ref = p₀/(R T); only masses depend on it

# The kernels' sources (and docstrings) are in coupling/_kernels_air.py, numba-free;
# coupling/native.py runs them ahead-of-time compiled (no numba in the process) or with njit.
air_step = _kernel(_src, "air_step", __name__)
face_gradients = _kernel(_src, "face_gradients", __name__)
_permeability_bins = _kernel(_src, "permeability_bins", __name__)
column_step = _kernel(_src, "column_step", __name__)
_end_pressures = _kernel(_src, "end_pressures", __name__)
_cell_gradients = _kernel(_src, "cell_gradients", __name__)


def permeability_per_bin(c, params):
    """Permeability per bin, m², from the particle fraction (floored at ``params.c_floor``).

    Parameters
    ----------
    c : (n,) array
        Particle fraction per bin.
    params : coupling.params.AirParams
    """
    return _permeability_bins(np.ascontiguousarray(c, dtype=float), fixed_permeability_m2(params),
                              float(params.c_floor), float(params.grain_diameter_m),
                              float(params.permeability_scale))


def fixed_permeability_m2(params) -> float:
    """The kernels' encoding of the permeability model: K of ``permeability = "fixed"``, m²,
    or 0 for Carman–Kozeny."""
    return float(params.permeability_m2) if params.permeability == "fixed" else 0.0


class AirColumn:
    """Stateful driver of :func:`air_step` for one air column of ``n_bins`` bins.

    Parameters
    ----------
    params : coupling.params.AirParams
    n_bins : int
        Number of bins (column length = n_bins × params.bin_width_m).
    particle_fraction : (n_bins,) array
        Initial c per bin; the air starts at rest at p₀ (initial air mass ρ_ref φ h per bin).
    initial_pressure_pa : (n_bins,) array or None
        Optional initial pressure profile, Pa (default p₀ everywhere).
    bin_width_m : float or None
        Bin width actually used, m (the hook adjusts ``params.bin_width_m`` so the bins tile
        the column); default ``params.bin_width_m``.
    bin_area_ratio, face_area_ratio : (n_bins,), (n_bins+1,) arrays or None
        Mean cross-section of each bin and area of each face over the tube's π R² (module
        docstring); None: a uniform tube.
    """

    def __init__(self, params, n_bins, particle_fraction, initial_pressure_pa=None,
                 bin_width_m=None, bin_area_ratio=None, face_area_ratio=None):
        self.params = params
        self.n_bins = int(n_bins)
        self.h_m = float(params.bin_width_m if bin_width_m is None else bin_width_m)
        self.n_exp = float(params.polytropic_exponent)
        self.p_ref_pa = float(params.p0_pa)
        self.rho_ref_kg_m3 = self.p_ref_pa / (AIR_SPECIFIC_GAS_CONSTANT_J_KG_K
                                              * REFERENCE_TEMPERATURE_K)
        self.top_kind = OPEN if params.top_boundary == "open" else CLOSED
        self.bot_kind = OPEN if params.bottom_boundary == "open" else CLOSED
        self.top_p_pa = params.top_end_pressure_pa
        self.bot_p_pa = params.bottom_end_pressure_pa
        c = np.asarray(particle_fraction, dtype=float)
        if c.shape != (self.n_bins,):
            raise ValueError(f"particle_fraction has shape {c.shape}, expected ({self.n_bins},)")
        self.phi = 1.0 - np.minimum(c, PARTICLE_FRACTION_CAP)
        if (bin_area_ratio is None) != (face_area_ratio is None):
            raise ValueError("bin_area_ratio and face_area_ratio go together")
        self.bin_area_ratio = self.face_area_ratio = None
        if bin_area_ratio is not None:
            self.bin_area_ratio = np.array(bin_area_ratio, dtype=float).reshape(self.n_bins)
            self.face_area_ratio = np.array(face_area_ratio, dtype=float).reshape(self.n_bins + 1)
        if initial_pressure_pa is None:
            self.pressure_pa = np.full(self.n_bins, self.p_ref_pa)
        else:
            self.pressure_pa = np.array(initial_pressure_pa, dtype=float)
        rho = self.rho_ref_kg_m3 * (self.pressure_pa / self.p_ref_pa) ** (1.0 / self.n_exp)
        self.mass_kg_m2 = rho * self.phi * self.h_m
        if self.bin_area_ratio is not None:
            self.mass_kg_m2 = self.mass_kg_m2 * self.bin_area_ratio
        self.face_flux_kg_m2_s = np.zeros(self.n_bins + 1)
        self.face_advection_m_s = np.zeros(self.n_bins + 1)
        self.velocity_m_s = np.zeros(self.n_bins)
        self.permeability_m2 = permeability_per_bin(c, params)
        # the area ratios the kernels scale by: ones in a tube (exact)
        self._bin_ratio = (np.ones(self.n_bins) if self.bin_area_ratio is None
                           else self.bin_area_ratio)
        self._face_ratio = (np.ones(self.n_bins + 1) if self.face_area_ratio is None
                            else self.face_area_ratio)
        self._k_fixed_m2 = fixed_permeability_m2(params)

    def density(self, p_pa):
        """Air density, kg/m³, at pressure p_pa (a float or an array) from the equation of
        state; a float stays a float (the hook asks for the top end's every refresh, where
        numpy on a scalar costs several µs)."""
        return self.rho_ref_kg_m3 * (p_pa / self.p_ref_pa) ** (1.0 / self.n_exp)

    def kernel_state(self):
        """The column's arguments of :func:`column_step` after (dt, p_bottom, c, v̄, w, has_w):
        area ratios, K's and the air's parameters, then its seven arrays, which the kernel
        updates in place (the hook's fused refresh, coupling/hook.py, takes the same)."""
        p = self.params
        return (self._bin_ratio, self._face_ratio, self._k_fixed_m2, float(p.c_floor),
                float(p.grain_diameter_m), float(p.permeability_scale), self.h_m,
                float(p.viscosity_pa_s), self.n_exp, self.p_ref_pa, self.rho_ref_kg_m3,
                self.top_kind, float(self.top_p_pa), self.bot_kind, int(p.newton_iterations),
                self.phi, self.permeability_m2, self.face_advection_m_s, self.velocity_m_s,
                self.mass_kg_m2, self.pressure_pa, self.face_flux_kg_m2_s)

    def step(self, dt_s, particle_fraction, grain_velocity_m_s, face_advection_m_s=None):
        """Advance by ``dt_s`` with the new binned c and v̄ (downward positive).

        ``face_advection_m_s`` (n+1,): the air carried by the grains through each face,
        (1 − c_f) v_f, m/s. The hook passes the exact plane-cut values
        (coupling/binning.face_fluxes), which keep the air moving with the grains consistent
        with the bins' porosity changes; default: from the bin averages,
        ¼ (φ_{j−1} + φ_j)(v_{j−1} + v_j) inside and φ v of the end bin at the ends.
        The porosity is kept ≥ 0.05 (a bin can never be solid; guards a pathological overlap
        burst). The column's arrays are updated in place (:func:`column_step`).
        """
        c = np.ascontiguousarray(particle_fraction, dtype=float)
        v = np.ascontiguousarray(grain_velocity_m_s, dtype=float)
        has_w = face_advection_m_s is not None
        w = (np.ascontiguousarray(face_advection_m_s, dtype=float) if has_w
             else self.face_advection_m_s)
        smallest = column_step(float(dt_s), float(self.bot_p_pa), c, v, w, int(has_w),
                               *self.kernel_state())
        self.check_mass(smallest, dt_s)
        return self.pressure_pa

    def check_mass(self, smallest_kg_m2, dt_s):
        """Raise if a step left a bin with no air (``smallest_kg_m2`` ≤ 0, the step's smallest
        bin mass)."""
        if not smallest_kg_m2 > 0.0:
            raise FloatingPointError(
                "air mass went non-positive in bins "
                f"{np.flatnonzero(self.mass_kg_m2 <= 0.0).tolist()}: time step {dt_s} s too "
                "large for the grain motion (the grains emptied a bin of air within one step)")

    # -- derived quantities ---------------------------------------------------------------------
    @property
    def total_mass_kg_m2(self) -> float:
        """Σ m_j, air mass in the column per unit (tube) cross-section, kg/m²."""
        return float(np.sum(self.mass_kg_m2))

    def end_pressures(self):
        """(p_top_end, p_bottom_end), Pa: the fixed values at open ends, the zero-flux wall
        extrapolation at closed ends (K/η) ∂p/∂z = φ v → p_wall = p_0 ∓ (h/2) η φ v / K."""
        return _end_pressures(self.pressure_pa, self.face_advection_m_s, self.permeability_m2,
                              self.h_m, float(self.params.viscosity_pa_s), self.top_kind,
                              float(self.top_p_pa), self.bot_kind, float(self.bot_p_pa))

    def face_pressure_gradient(self):
        """∂p/∂z on the faces, Pa/m (z down)."""
        p_top, p_bot = self.end_pressures()
        return face_gradients(self.pressure_pa, p_top, p_bot, self.h_m)

    def cell_pressure_gradient(self):
        """∂p/∂z per bin, Pa/m: mean of its two face gradients (telescopes to the end pressures)."""
        p_top, p_bot = self.end_pressures()
        out = np.empty(self.n_bins)
        _cell_gradients(self.pressure_pa, p_top, p_bot, self.h_m, out)
        return out

    def superficial_air_flux_m_s(self):
        """Volume flux q_a on the faces, m/s, downward positive (mass flux / face density)."""
        p_top, p_bot = self.end_pressures()
        rho = self.density(self.pressure_pa)
        rho_face = np.empty(self.n_bins + 1)
        rho_face[1:-1] = 0.5 * (rho[:-1] + rho[1:])
        rho_face[0] = 0.5 * (rho[0] + self.density(p_top))
        rho_face[-1] = 0.5 * (rho[-1] + self.density(p_bot))
        if self.face_area_ratio is not None:
            rho_face = rho_face * self.face_area_ratio
        return self.face_flux_kg_m2_s / rho_face

    def top_volume_flux_m_s(self):
        """Air volume flux entering through the top, m/s (superficial, at the top end's density;
        the paper's Q_a/(π R²)). Positive = air flowing down into the column."""
        p_top, _ = self.end_pressures()
        return float(self.face_flux_kg_m2_s[0]) / self.density(p_top)

    def diffusivity_m2_s(self):
        """Pressure diffusivity D = n p K/(φ η_a) per bin, m²/s (SPEC §4.4 with γ → n)."""
        return (self.n_exp * self.pressure_pa * self.permeability_m2
                / (self.phi * self.params.viscosity_pa_s))
