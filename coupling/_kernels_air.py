"""Sources of the air kernels of coupling/air.py, free of numba (SPEC §4).

The scheme and its documentation are in coupling/air.py, which is the module to import. Plain
Python functions in numba's nopython subset, compiled by coupling/native.py ahead of time
(``numba.pycc``) or, as a fallback, with ``numba.njit``; see coupling/_kernels_binning.py for
the meaning of ``JIT_OPTIONS``, ``NATIVE_SIGNATURES`` and ``OUTPUT_ARGUMENTS``.
"""
from __future__ import annotations

import numpy as np

from continuum.relations import PARTICLE_FRACTION_CAP

OPEN = 0
CLOSED = 1


def _thomas(lower, diag, upper, rhs):
    """Solve a tridiagonal system (lower[0] and upper[-1] unused); returns x."""
    n = diag.shape[0]
    c_prime = np.empty(n)
    d_prime = np.empty(n)
    c_prime[0] = upper[0] / diag[0]
    d_prime[0] = rhs[0] / diag[0]
    for i in range(1, n):
        denom = diag[i] - lower[i] * c_prime[i - 1]
        c_prime[i] = upper[i] / denom if i < n - 1 else 0.0
        d_prime[i] = (rhs[i] - lower[i] * d_prime[i - 1]) / denom
    x = np.empty(n)
    x[n - 1] = d_prime[n - 1]
    for i in range(n - 2, -1, -1):
        x[i] = d_prime[i] - c_prime[i] * x[i + 1]
    return x


def _faces(p, rho, drho, w_face, k_bin, h, eta, top_kind, top_p, bot_kind, bot_p,
           p_ref, rho_ref, n_exp):
    """Face mass fluxes F (n+1,) and their derivatives dF/dp_left, dF/dp_right (n+1,).

    Face f sits between bin f−1 (left, shallower) and bin f (right, deeper); face 0 is the
    top end, face n the bottom end.
    """
    n = p.shape[0]
    flux = np.zeros(n + 1)
    d_left = np.zeros(n + 1)
    d_right = np.zeros(n + 1)
    for f in range(1, n):
        kf = 2.0 * k_bin[f - 1] * k_bin[f] / (k_bin[f - 1] + k_bin[f])
        rho_f = 0.5 * (rho[f - 1] + rho[f])
        cond = rho_f * kf / (eta * h)
        w = w_face[f]
        if w > 0.0:
            flux[f] = -cond * (p[f] - p[f - 1]) + w * rho[f - 1]
            d_left[f] = cond + w * drho[f - 1]
            d_right[f] = -cond
        else:
            flux[f] = -cond * (p[f] - p[f - 1]) + w * rho[f]
            d_left[f] = cond
            d_right[f] = -cond + w * drho[f]
    if top_kind == OPEN:
        rho_e = rho_ref * (top_p / p_ref) ** (1.0 / n_exp)
        cond = 0.5 * (rho_e + rho[0]) * k_bin[0] / (eta * 0.5 * h)
        w = w_face[0]
        if w > 0.0:
            flux[0] = -cond * (p[0] - top_p) + w * rho_e
            d_right[0] = -cond
        else:
            flux[0] = -cond * (p[0] - top_p) + w * rho[0]
            d_right[0] = -cond + w * drho[0]
    if bot_kind == OPEN:
        rho_e = rho_ref * (bot_p / p_ref) ** (1.0 / n_exp)
        cond = 0.5 * (rho_e + rho[n - 1]) * k_bin[n - 1] / (eta * 0.5 * h)
        w = w_face[n]
        if w > 0.0:
            flux[n] = -cond * (bot_p - p[n - 1]) + w * rho[n - 1]
            d_left[n] = cond + w * drho[n - 1]
        else:
            flux[n] = -cond * (bot_p - p[n - 1]) + w * rho_e
            d_left[n] = cond
    return flux, d_left, d_right


def _density_and_faces(p, rho, drho, w_face_m_s, k_bin_m2, h_m, eta_pa_s, top_kind, top_p_pa,
                       bot_kind, bot_p_pa, p_ref_pa, rho_ref_kg_m3, n_exp):
    """Fill ρ(p) and dρ/dp (the equation of state inverted) in place, then the face fluxes
    and their derivatives at that state (:func:`_faces`)."""
    inv_n = 1.0 / n_exp
    for j in range(p.shape[0]):
        rho[j] = rho_ref_kg_m3 * (p[j] / p_ref_pa) ** inv_n
        drho[j] = rho[j] * inv_n / p[j]
    return _faces(p, rho, drho, w_face_m_s, k_bin_m2, h_m, eta_pa_s, top_kind, top_p_pa,
                  bot_kind, bot_p_pa, p_ref_pa, rho_ref_kg_m3, n_exp)


def air_step(mass_kg_m2, phi, w_face_m_s, k_bin_m2, dt_s, h_m, eta_pa_s, n_exp, p_ref_pa,
             rho_ref_kg_m3, top_kind, top_p_pa, bot_kind, bot_p_pa, n_iter):
    """Advance the air column by one implicit step.

    Parameters
    ----------
    mass_kg_m2 : (n,) float64
        Air mass per unit tube cross-section in each bin at the old time, kg/m².
    phi : (n,) float64
        Porosity 1 − c at the NEW time (from the DEM binning), > 0.
    w_face_m_s : (n+1,) float64
        Superficial velocity of the air carried by the grains through each face, (1 − c) v at
        the face, m/s, downward positive (face 0 = top end, face n = bottom end).
    k_bin_m2 : (n,) float64
        Permeability per bin, m², > 0.
    dt_s, h_m, eta_pa_s : float
        Time step (s), bin width (m), air viscosity (Pa·s).
    n_exp : float
        Polytropic exponent: γ (isentropic) or 1 (isothermal).
    p_ref_pa, rho_ref_kg_m3 : float
        Reference state of the equation of state p = p_ref (ρ/ρ_ref)^n.
    top_kind, bot_kind : int
        0 open (fixed pressure), 1 closed (zero flux).
    top_p_pa, bot_p_pa : float
        Pressures of open ends, Pa.
    n_iter : int
        Newton iterations.

    Returns
    -------
    mass_new : (n,) float64
        Conservatively updated air mass, kg/m².
    p_new : (n,) float64
        Pressure from the new mass, Pa.
    face_flux : (n+1,) float64
        Air mass flux through each face during the step, kg/(m² s), downward positive.
    """
    n = mass_kg_m2.shape[0]
    rho = np.empty(n)
    drho = np.empty(n)
    p = np.empty(n)
    for j in range(n):
        rho[j] = mass_kg_m2[j] / (phi[j] * h_m)
        p[j] = p_ref_pa * (rho[j] / rho_ref_kg_m3) ** n_exp
    lower = np.empty(n)
    diag = np.empty(n)
    upper = np.empty(n)
    rhs = np.empty(n)
    for _ in range(n_iter):
        flux, d_left, d_right = _density_and_faces(
            p, rho, drho, w_face_m_s, k_bin_m2, h_m, eta_pa_s, top_kind, top_p_pa, bot_kind,
            bot_p_pa, p_ref_pa, rho_ref_kg_m3, n_exp)
        for j in range(n):
            # R_j = φ h ρ(p_j) − m_j + Δt (F_{j+1} − F_j); face j+1 has bin j on its left.
            rhs[j] = -(phi[j] * h_m * rho[j] - mass_kg_m2[j] + dt_s * (flux[j + 1] - flux[j]))
            diag[j] = phi[j] * h_m * drho[j] + dt_s * (d_left[j + 1] - d_right[j])
            lower[j] = -dt_s * d_left[j] if j > 0 else 0.0
            upper[j] = dt_s * d_right[j + 1] if j < n - 1 else 0.0
        delta = _thomas(lower, diag, upper, rhs)
        for j in range(n):
            p[j] += delta[j]
            if p[j] <= 0.0:
                p[j] = 1e-3 * p_ref_pa   # guard; the conservative update below decides
    flux, d_left, d_right = _density_and_faces(
        p, rho, drho, w_face_m_s, k_bin_m2, h_m, eta_pa_s, top_kind, top_p_pa, bot_kind,
        bot_p_pa, p_ref_pa, rho_ref_kg_m3, n_exp)
    mass_new = np.empty(n)
    p_new = np.empty(n)
    for j in range(n):
        mass_new[j] = mass_kg_m2[j] - dt_s * (flux[j + 1] - flux[j])
        p_new[j] = p_ref_pa * (mass_new[j] / (phi[j] * h_m * rho_ref_kg_m3)) ** n_exp
    return mass_new, p_new, flux


def face_gradients(p_pa, p_top_end_pa, p_bot_end_pa, h_m):
    """∂p/∂z on the n+1 faces, Pa/m (z down), end faces against the end pressures at h/2."""
    n = p_pa.shape[0]
    g = np.empty(n + 1)
    g[0] = (p_pa[0] - p_top_end_pa) / (0.5 * h_m)
    for f in range(1, n):
        g[f] = (p_pa[f] - p_pa[f - 1]) / h_m
    g[n] = (p_bot_end_pa - p_pa[n - 1]) / (0.5 * h_m)
    return g


def force_coefficients(c, grain_velocity_m_s, pressure_gradient_pa_m, permeability_m2,
                       viscosity_pa_s, c_floor):
    """Per-bin coefficients of the per-bead air force: the kernel of
    coupling.forces.bin_force_coefficients (its docstring has the physics and the units).
    β = η (1 − c')²/K with c' = c clipped to [c_floor, 0.95]; with c_eff = max(c, c_floor),
    b = β/c_eff and a = (−G + β v̄)/c_eff. Returns (a, b)."""
    n = c.shape[0]
    a = np.empty(n)
    b = np.empty(n)
    for j in range(n):
        cj = c[j]
        clipped = min(max(cj, c_floor), PARTICLE_FRACTION_CAP)
        beta = viscosity_pa_s * (1.0 - clipped) ** 2 / permeability_m2[j]
        c_eff = max(cj, c_floor)
        b[j] = beta / c_eff
        a[j] = (-pressure_gradient_pa_m[j] + beta * grain_velocity_m_s[j]) / c_eff
    return a, b


def carman_kozeny_bins(c, c_floor, grain_diameter_m, scale):
    """Carman–Kozeny permeability per bin, m² (SPEC §4.5): s (1 − c)³ d² / (180 c²) at c
    floored at ``c_floor`` (continuum.relations.carman_kozeny_permeability, as one loop: the
    hook evaluates it every refresh)."""
    n = c.shape[0]
    k = np.empty(n)
    d2 = grain_diameter_m * grain_diameter_m
    for j in range(n):
        cj = max(c[j], c_floor)
        phi = 1.0 - cj
        k[j] = phi * phi * phi * d2 / (180.0 * (cj * cj)) * scale
    return k


def permeability_bins(c, k_fixed_m2, c_floor, grain_diameter_m, scale):
    """The permeability per bin, m², of either model: ``k_fixed_m2`` × ``scale`` in every bin
    when ``k_fixed_m2`` > 0 (``permeability = "fixed"``), else :func:`carman_kozeny_bins`."""
    if k_fixed_m2 > 0.0:
        n = c.shape[0]
        k = np.empty(n)
        for j in range(n):
            k[j] = k_fixed_m2 * scale
        return k
    return carman_kozeny_bins(c, c_floor, grain_diameter_m, scale)


def end_pressures(p_pa, w_face_m_s, k_bin_m2, h_m, eta_pa_s, top_kind, top_p_pa, bot_kind,
                  bot_p_pa):
    """(p_top_end, p_bottom_end), Pa: an open end's fixed value, a closed end's zero-flux wall
    extrapolation (K/η) ∂p/∂z = φ v → p_wall = p_0 ∓ (h/2) η w / K (coupling/air.py)."""
    n = p_pa.shape[0]
    p_top = top_p_pa
    if top_kind != OPEN:
        g = eta_pa_s * w_face_m_s[0] / k_bin_m2[0]
        p_top = p_pa[0] - 0.5 * h_m * g
    p_bot = bot_p_pa
    if bot_kind != OPEN:
        g = eta_pa_s * w_face_m_s[n] / k_bin_m2[n - 1]
        p_bot = p_pa[n - 1] + 0.5 * h_m * g
    return p_top, p_bot


def cell_gradients(p_pa, p_top_end_pa, p_bot_end_pa, h_m, out):
    """∂p/∂z per bin into ``out`` (n,), Pa/m (z down): the mean of its two face gradients
    (:func:`face_gradients`), which telescopes to the end pressures."""
    g = face_gradients(p_pa, p_top_end_pa, p_bot_end_pa, h_m)
    for j in range(out.shape[0]):
        out[j] = 0.5 * (g[j] + g[j + 1])


def column_step(dt_s, bot_p_pa, c, grain_velocity_m_s, w_in_m_s, has_w, bin_area_ratio,
                face_area_ratio, k_fixed_m2, c_floor, grain_diameter_m, k_scale, h_m, eta_pa_s,
                n_exp, p_ref_pa, rho_ref_kg_m3, top_kind, top_p_pa, bot_kind, n_iter,
                phi, k_bin_m2, w_face_m_s, velocity_m_s, mass_kg_m2, p_pa, flux_kg_m2_s):
    """One step of ``AirColumn.step`` (coupling/air.py), in place on the column's arrays.

    From the new binned c (n,) and v̄ (n,, downward positive): φ = 1 − min(c, 0.95), K per bin
    (``k_fixed_m2 · k_scale`` when ``k_fixed_m2 > 0``, else Carman–Kozeny), the air the grains
    carry through the faces w (n+1,) — ``w_in_m_s`` when ``has_w``, else from the bin
    averages, ¼ (φ_{j−1} + φ_j)(v_{j−1} + v_j) inside and φ v of the end bin at the ends — and
    one :func:`air_step` on φ, K and w scaled by the bins' and faces' area ratios (ones in a
    tube). Outputs (written): φ, K, w, v̄ (``velocity_m_s``), the air mass, pressure and face
    mass flux. Returns the smallest new air mass, kg/m² (≤ 0: the step failed; the caller
    raises).
    """
    n = c.shape[0]
    for j in range(n):
        phi[j] = 1.0 - min(c[j], PARTICLE_FRACTION_CAP)
        velocity_m_s[j] = grain_velocity_m_s[j]
    k = permeability_bins(c, k_fixed_m2, c_floor, grain_diameter_m, k_scale)
    for j in range(n):
        k_bin_m2[j] = k[j]
    if has_w:
        for f in range(n + 1):
            w_face_m_s[f] = w_in_m_s[f]
    else:
        for f in range(1, n):
            w_face_m_s[f] = 0.25 * (phi[f - 1] + phi[f]) * (velocity_m_s[f - 1] + velocity_m_s[f])
        w_face_m_s[0] = phi[0] * velocity_m_s[0]
        w_face_m_s[n] = phi[n - 1] * velocity_m_s[n - 1]
    phi_a = np.empty(n)
    k_a = np.empty(n)
    w_a = np.empty(n + 1)
    for j in range(n):
        phi_a[j] = phi[j] * bin_area_ratio[j]
        k_a[j] = k_bin_m2[j] * bin_area_ratio[j]
    for f in range(n + 1):
        w_a[f] = w_face_m_s[f] * face_area_ratio[f]
    mass, p, flux = air_step(mass_kg_m2, phi_a, w_a, k_a, dt_s, h_m, eta_pa_s, n_exp, p_ref_pa,
                             rho_ref_kg_m3, top_kind, top_p_pa, bot_kind, bot_p_pa, n_iter)
    smallest = mass[0]
    for j in range(n):
        smallest = min(smallest, mass[j])
        mass_kg_m2[j] = mass[j]
        p_pa[j] = p[j]
    for f in range(n + 1):
        flux_kg_m2_s[f] = flux[f]
    return smallest


JIT_OPTIONS = {"_thomas": {}, "_faces": {}, "_density_and_faces": {}, "air_step": {},
               "face_gradients": {}, "force_coefficients": {}, "carman_kozeny_bins": {},
               "permeability_bins": {},
               "end_pressures": {}, "cell_gradients": {}, "column_step": {}}

# column_step's arguments after (dt_s, bot_p_pa): c, v̄, w_in, has_w, the area ratios, K's
# parameters, the air's parameters, then the column's seven written arrays
_COLUMN = ("{a}, {a}, {a}, intp, {a}, {a}, f8, f8, f8, f8, f8, f8, f8, f8, f8, intp, f8, intp,"
           " intp, {a}, {a}, {a}, {a}, {a}, {a}, {a}")
COLUMN_STEP_ARGUMENTS = _COLUMN.format(a="f8[::1]")
COLUMN_STEP_ARGUMENTS_ANY = _COLUMN.format(a="f8[:]")

NATIVE_SIGNATURES = {
    "air_step": (
        "UniTuple(f8[::1], 3)(f8[::1], f8[::1], f8[::1], f8[::1], f8, f8, f8, f8, f8, f8,"
        " intp, f8, intp, f8, intp)",
        "UniTuple(f8[::1], 3)(f8[:], f8[:], f8[:], f8[:], f8, f8, f8, f8, f8, f8,"
        " intp, f8, intp, f8, intp)"),
    "face_gradients": ("f8[::1](f8[::1], f8, f8, f8)", "f8[::1](f8[:], f8, f8, f8)"),
    "carman_kozeny_bins": ("f8[::1](f8[::1], f8, f8, f8)", "f8[::1](f8[:], f8, f8, f8)"),
    "permeability_bins": ("f8[::1](f8[::1], f8, f8, f8, f8)",
                          "f8[::1](f8[:], f8, f8, f8, f8)"),
    "force_coefficients": (
        "UniTuple(f8[::1], 2)(f8[::1], f8[::1], f8[::1], f8[::1], f8, f8)",
        "UniTuple(f8[::1], 2)(f8[:], f8[:], f8[:], f8[:], f8, f8)"),
    "end_pressures": ("UniTuple(f8, 2)(f8[::1], f8[::1], f8[::1], f8, f8, intp, f8, intp, f8)",
                      "UniTuple(f8, 2)(f8[:], f8[:], f8[:], f8, f8, intp, f8, intp, f8)"),
    "cell_gradients": ("void(f8[::1], f8, f8, f8, f8[::1])", "void(f8[:], f8, f8, f8, f8[:])"),
    "column_step": ("f8(f8, f8, " + COLUMN_STEP_ARGUMENTS + ")",
                    "f8(f8, f8, " + COLUMN_STEP_ARGUMENTS_ANY + ")"),
}
OUTPUT_ARGUMENTS = {"cell_gradients": (4,), "column_step": tuple(range(21, 28))}
