"""The paper's numerical experiment: a low-c bubble rising in static packing (SPEC §4–5).

Equations (lab frame, z down, downward velocities positive; SPEC §4.1, §4.4, §4.10)
-----------------------------------------------------------------------------------
    ∂c/∂t = −∂(c v)/∂z
    ∂v/∂t = −v ∂v/∂z + J (c_max − c) (g − (1/(ρ c)) ∂p/∂z)
    ∂p/∂t = −v ∂p/∂z − γ p/(1 − c) ∂v/∂z + D ∂²p/∂z²,     D = γ p K / ((1 − c) η_a)

Front frame
-----------
The blockage front (lower end of the bubble) moves at v_bf < 0 (upward). With
ξ = z − z_f(t) and the relative velocity w = v − v_bf (> 0: in this frame everything,
bubble and packing, streams down into or away from the front), and since v_bf does not
depend on ξ:

    ∂c/∂t = −∂(c w)/∂ξ,   ∂v/∂t = −∂(w²/2)/∂ξ + J (c_max − c)(g − ∂p/∂ξ /(ρ c)),
    ∂p/∂t = −w ∂p/∂ξ − γ p/(1 − c) ∂v/∂ξ + D ∂²p/∂ξ².

Above the front (ξ < 0) all three are solved; below it (ξ > 0, static, c = c_max, v = 0)
only the pressure evolves (advected at w = −v_bf and diffusing). At the front (SPEC §5):

    grains:  (v⁺ − v_bf) c⁺ = −v_bf c_max   ⇒  v_bf = −v⁺ c⁺ / (c_max − c⁺)      (each step)
    air:     v⁺ − (K/η_a) ∂p/∂ξ|₊ = −(K/η_a) ∂p/∂ξ|₋                           (each step)

with ⁺ the side above the front. p is continuous there; ∂p/∂ξ jumps by η_a v⁺/K.
Far away p = p₀; the top of the domain feeds c = c_max, v = 0.

Discretisation
--------------
Staggered 1D grid of ``n`` cells of width dξ; the front sits on node ``nf`` (cells
0…nf−1 above, nf…n−1 below). c and v are cell values, p is a node value, so ∂p/∂ξ at a
cell and ∂v/∂ξ at a node are centred two-point differences. Explicit (forward) Euler in
time, as the paper. c and v: conservative fluxes F = c w and w²/2 (the latter is the
upwind v ∂v/∂z of the paper) at the faces, with the face values taken from the upwind side
(w > 0: the cell above; the top ghost cell is c_max, v = 0). ``advection_scheme``:

- ``"second_order"`` (default): face values from a κ = 1/3 reconstruction of the upwind
  cell, q_f = q_i + ½ s_i, s_i = (q_i − q_{i−1} + 2(q_{i+1} − q_i))/3 (third-order fluxes),
  Koren-limited for c (TVD, so c never exceeds c_max) and unlimited for v (no bound to
  keep; 4 % cheaper, ΔA_p/Δz changes by 1e-4); the
  front face extrapolated from the last two cells, 1.5 q_{nf−1} − 0.5 q_{nf−2}; p advected
  with the centred difference w (p_{j+1} − p_{j−1})/(2 dξ). Observed order 2.
- ``"upwind_cv"``: first-order upwind c and v (last cell at the front), centred p.
- ``"first_order"``: upwind c, v and p (the former default: its ΔA_p/Δz at 2 mm is
  ≈ 10 % below the mesh-converged value).

Centred advection under forward Euler is stable because the pressure diffuses: the cell
Péclet number w dξ/D is ≈ 0.06 at the paper's parameters; the time step also obeys
(w + a)² dt ≤ 2D, never binding there. ∂²p/∂ξ² is centred. The front node is not
advanced by the PDE: it is set from the air jump condition with second-order one-sided
gradients,

    (K/η_a) [(3p_f − 4p_{f−1} + p_{f−2}) + (3p_f − 4p_{f+1} + p_{f+2})]/(2 dξ) = v⁺,

and v_bf is recomputed from the grain jump condition with the face values c⁺, v⁺ of the
scheme (:func:`front_state`). With that v_bf the grain flux into the front equals the flux
c_max·|v_bf| fed at the top, so the grain deficit ∫(c_max − c) dξ is conserved to
round-off.

Time step: dt = safety / (2 D_max/dξ² + (w_max + a_max)/dξ), the monotonicity limit of
explicit upwind advection–diffusion, with a² = γ p J (c_max − c)/((1 − c) ρ c) the speed
of the p–v waves the J closure carries (bounded above by its factors' extremes); clipped to
land on every snapshot time. Forward Euler of that wave pair alone would be unstable; the
diffusion D ∂²p/∂ξ² stabilises it as long as a² dt ≲ 2D, which holds by orders of magnitude
(a ≈ 10 m/s, dt ≈ 4 µs, D ≈ 0.4 m²/s).

Short waves: the J closure is ill-posed
---------------------------------------
Linearised about packing at (or near) c_max, a perturbation e^{ikξ+σt} of the deficit u
and of v obeys σ u = i k c v, σ v = J g u (the mobility J (c_max − c) times gravity), so
σ² = i k c J g: the growth rate Re σ = √(k c J g / 2) has no upper bound in k (Hadamard
ill-posed; the pressure coupling only subtracts a²/D ≈ 260 s⁻¹ inside the bubble). At the
grid scale of 1 mm, √(k c J g/2) ≈ 2000 s⁻¹. A scheme therefore converges only while its
own dissipation keeps the seeds (round-off, any step in the data) from growing: upwind's
numerical grain diffusion w dξ/2 (≈ 0.012 m²/s at 2 mm) does at every mesh tried
(0.25 mm included); the second-order scheme's dissipation ∝ dξ³ does at 2 and 1 mm (the
same ΔA_p/Δz as the extrapolated upwind sequence, within 0.2 %) but not at 0.5 mm, where
round-off grows by e^{30} in 27 ms and spoils the run far above the bubble. The paper's
results are those of its scheme (explicit upwind at 2 mm), whose numerical diffusion is
part of what it computed; continuum/reproduce.py says where that matters.

The known trap
--------------
The problem is also convectively unstable: in the front frame everything streams down into
the front, and any deficit on its way grows. Packing at exactly c_max never starts to move
(the J term vanishes), so the bubble seen at 27 ms is made of what was the initial 1/cosh
tail: the front eats ≈ 0.32 m of it at the defaults, material that started at 1e-3 of the
peak deficit. A tail truncated by the top boundary (or cut too high) is a step in that
material; it grows on its way down into a spurious second structure whose size depends on
the mesh, and when it reaches the front the run degenerates (c⁺ → c_max). The initial
tails are therefore tapered smoothly (a C∞ step between the levels 100·``tail_cutoff`` and
``tail_cutoff`` = 1e-7, i.e. 0.61–0.84 m above the front at the default width) to exactly
zero, the domain is checked to hold the taper, and the top boundary only ever feeds exact
static packing; tests/continuum/test_continuum_bubble.py checks that moving either boundary
or the cut changes nothing (< 1e-3) and that a hard 1 % cut does break the run.

Kernels (``@njit(cache=True)``) take arrays and scalars only; :func:`run_bubble` is the
thin driver that unpacks :class:`continuum.params.BubbleParams`, and
:func:`run_bubble_batch` runs many parameter sets in parallel (numba ``prange``).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import llvmlite.ir as llvm_ir
import numba
import numpy as np
from numba import njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic

from continuum import relations
from continuum.params import BubbleParams
from continuum.validate import ParameterError

__all__ = ["BubbleResult", "run_bubble", "run_bubble_batch", "initial_profiles",
           "front_speed", "euler_step", "integrate_bubble", "amplification",
           "SimulationError", "RESULT_KEYS"]

# LLVM fast-math and numpy's error model (no zero-division checks) let the loops vectorise
# (the README has the figures). Fast-math lets LLVM assume no NaN/Inf, so the blow-up
# check runs on running sums of v and p in a helper compiled WITHOUT fast-math (NaN and
# Inf propagate through sums in the hardware).
_FASTMATH = True


def _llvm_binary(name):
    """A numba intrinsic for the LLVM float64 intrinsic ``name`` of two arguments."""
    @intrinsic
    def _op(typingctx, a, b):
        def codegen(context, builder, signature, args):
            d = llvm_ir.DoubleType()
            fn = cgutils.get_or_insert_function(builder.module,
                                                llvm_ir.FunctionType(d, [d, d]), name)
            return builder.call(fn, args, fastmath=("fast",))
        return types.float64(types.float64, types.float64), codegen
    return _op


# min/max of two floats as LLVM's minnum/maxnum. Python's min/max compile to a compare and
# a select that LLVM does not recognise as a min/max reduction, so a loop reducing with
# them stays scalar; with these it vectorises. The values are the same (they differ only
# for NaN operands, and NaNs are caught by the checksum, see _finite).
_fmin = _llvm_binary("llvm.minnum.f64")
_fmax = _llvm_binary("llvm.maxnum.f64")


@njit(cache=True)
def _finite(a, b, c):
    """True when the three checksums are finite and below 1e300 (no fast-math here)."""
    return abs(a) < 1e300 and abs(b) < 1e300 and abs(c) < 1e300


# Advection schemes (BubbleParams.advection_scheme -> kernel code): a bit mask,
# 1 = c second order, 2 = v second order, 4 = p centred.
_C_HI, _V_HI, _P_CENTRED = 1, 2, 4
SCHEME_CODES = {"second_order": _C_HI | _V_HI | _P_CENTRED, "upwind_cv": _P_CENTRED,
                "first_order": 0}
# (the kernel treats c and v alike: both or neither second order)

# Status codes returned by the kernel.
_OK, _TOO_MANY_STEPS, _FRONT_DEGENERATE, _NONFINITE = 0, 1, 2, 3
_STATUS_TEXT = {
    _TOO_MANY_STEPS: "the run needed more time steps than max_steps",
    _FRONT_DEGENERATE: "the front state became degenerate (c⁺ ≥ c_max or w⁺ < 0): "
                       "the bubble filled up or grains overtook the front",
    _NONFINITE: "a field became non-finite (numerical blow-up)",
}
# Columns of the per-step history array.
H_TIME, H_FRONT_Z, H_FRONT_V, H_PMIN, H_VMAX, H_DEFMAX, H_DEFICIT, H_JUMP, H_DT = range(9)
N_HIST = 9


class SimulationError(RuntimeError):
    """A bubble run that could not be completed (blow-up, degenerate front, step cap)."""


# ---------------------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------------------
@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def front_speed(c_plus, v_plus, c_max):
    """Blockage-front velocity v_bf, m/s (negative = upward), from the grain jump condition.

    (v⁺ − v_bf) c⁺ = −v_bf c_max  ⇒  v_bf = −v⁺ c⁺ / (c_max − c⁺)   (SPEC §4.8, §5).
    """
    return -v_plus * c_plus / (c_max - c_plus)


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def _koren_slope(d_up, d_down):
    """Limited slope of a cell from its upwind and downwind differences (Koren's limiter).

    In smooth monotone regions it is (d_up + 2 d_down)/3, the κ = 1/3 reconstruction whose
    fluxes are third-order; at extrema it is 0 and elsewhere at most twice either
    difference (TVD), so the face values never overshoot the neighbouring cells and c never
    exceeds c_max: with c > c_max the J closure's mobility J (c_max − c) turns negative.
    Written with min/max only (sign·min(2|d_up|, |d_up + 2 d_down|/3, 2|d_down|) when the
    signs agree, else 0) so that the face loop vectorises.
    """
    a = 2.0 * d_up
    b = (d_up + 2.0 * d_down) * (1.0 / 3.0)
    e = 2.0 * d_down
    return max(0.0, min(min(a, b), e)) + min(0.0, max(max(a, b), e))


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def front_state(c, v, nf, scheme):
    """(c⁺, v⁺): the grain state on the upper side of the front (face ``nf``).

    A first-order field (``scheme`` without its bit): the last cell's value. A second-order
    one: the linear extrapolation of the last two cells to the face, 1.5 q_{nf−1} −
    0.5 q_{nf−2} (the cell below the front is not used: c and v jump there).
    """
    cp = (1.5 * c[nf - 1] - 0.5 * c[nf - 2]) if (scheme & _C_HI) else c[nf - 1]
    vp = (1.5 * v[nf - 1] - 0.5 * v[nf - 2]) if (scheme & _V_HI) else v[nf - 1]
    return cp, vp


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def _front_pressure(p, nf, dxi, v_plus, k_over_eta):
    """p at the front node from the air jump condition (second-order one-sided gradients)."""
    return (4.0 * p[nf - 1] + 4.0 * p[nf + 1] - p[nf - 2] - p[nf + 2]
            + 2.0 * dxi * v_plus / k_over_eta) / 6.0


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def jump_residual(p, nf, dxi, v_plus, k_over_eta):
    """[v⁺ − (K/η_a)(∂p/∂ξ|₊ − ∂p/∂ξ|₋)] / v⁺ with the kernel's one-sided gradients.

    Relative to v⁺ when v⁺ > 0; the absolute residual (m/s) when v⁺ = 0.
    """
    grad_above = (3.0 * p[nf] - 4.0 * p[nf - 1] + p[nf - 2]) / (2.0 * dxi)
    grad_below = (-3.0 * p[nf] + 4.0 * p[nf + 1] - p[nf + 2]) / (2.0 * dxi)
    residual = v_plus - k_over_eta * (grad_above - grad_below)
    if v_plus > 0.0:
        return residual / v_plus
    return residual


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def euler_step(c, v, p, v_bf, nf, dxi, dt, J, k_over_eta, c_max, gamma, p_amb, g, rho,
               diff_const, local_diffusivity, diffusion_in_flowing, scheme, flux_c, flux_v,
               c_new, v_new, p_new):
    """One explicit Euler step of c, v (cells above the front) and p (all nodes).

    Parameters
    ----------
    c, v : (n,) cell particle fraction and grain velocity, m/s (down positive).
    p : (n+1,) node pressure, Pa. v_bf : front velocity of this step, m/s (from
        :func:`front_state` of this state, so the flux into the front is c_max |v_bf|).
    nf : front node (cells 0…nf−1 above). dxi, dt : mesh (m) and step (s).
    J, k_over_eta (K/η_a, m²/(Pa s)), c_max, gamma, p_amb (Pa), g, rho : physics.
    diff_const : D (m²/s) when not ``local_diffusivity``.
    scheme : a value of SCHEME_CODES (bit mask: _C_HI, _V_HI κ = 1/3 upwind-biased faces of
        c (Koren-limited) and v, else upwind; _P_CENTRED centred advection of p, else upwind).
    flux_c, flux_v : (n+1,) scratch for the face fluxes c w and w²/2.
    c_new, v_new, p_new : outputs (cells below the front are left as they are; nodes 0
        and n keep p₀; the front node is set from the air jump condition).

    Returns
    -------
    (v_max, v_min, deficit_max, deficit_sum, a_max, p_min, p_max, checksum) of the new
    state: the diagnostics and the next step's stability inputs (deficit_sum over cells;
    a_max an upper bound of the p–v wave speed, m/s; checksum Σv + Σp + Σ(c_max − c), which
    is non-finite as soon as any value is).

    Notes
    -----
    Each update and each reduction is its own branch-free loop so that LLVM vectorises it
    (one fused loop with branches, or the reductions folded into the update loops, ran
    several times slower); the min/max reductions go through :data:`_fmin`/:data:`_fmax`
    and every neighbour index is provably non-negative, for the same reason.
    """
    n = c.shape[0]
    inv_dx = 1.0 / dxi
    inv_dx2 = inv_dx * inv_dx
    lam = dt * inv_dx
    # ---- grain face fluxes above the front (w > 0: the upwind side is the cell above).
    # face 0: top ghost cell, static packing (c = c_max, v = 0); face nf: the front.
    w_top = -v_bf
    flux_c[0] = c_max * w_top
    flux_v[0] = 0.5 * w_top * w_top
    if scheme & (_C_HI | _V_HI):
        # face 1: the upwind cell 0 has the static ghost cell above it
        cf = c[0] + 0.5 * _koren_slope(c[0] - c_max, c[1] - c[0])
        wf = v[0] + (1.0 / 6.0) * (v[0] + 2.0 * (v[1] - v[0])) - v_bf
        flux_c[1] = cf * wf
        flux_v[1] = 0.5 * wf * wf
        # faces 2…nf−1, indexed from the cell two above (numba's negative-index check on
        # c[k − 2] kept the loop from vectorising: 5x slower)
        for i in range(nf - 2):
            c0, c1, c2 = c[i], c[i + 1], c[i + 2]
            v0, v1, v2 = v[i], v[i + 1], v[i + 2]
            cf = c1 + 0.5 * _koren_slope(c1 - c0, c2 - c1)
            wf = v1 + (1.0 / 6.0) * (v1 - v0 + 2.0 * (v2 - v1)) - v_bf   # v: unlimited
            flux_c[i + 2] = cf * wf
            flux_v[i + 2] = 0.5 * wf * wf
    else:
        for k in range(1, nf):
            wf = v[k - 1] - v_bf
            flux_c[k] = c[k - 1] * wf
            flux_v[k] = 0.5 * wf * wf
    c_plus, v_plus = front_state(c, v, nf, scheme)
    w_plus = v_plus - v_bf
    flux_c[nf] = c_plus * w_plus
    flux_v[nf] = 0.5 * w_plus * w_plus
    for i in range(nf):
        c_new[i] = c[i] - lam * (flux_c[i + 1] - flux_c[i])
        v_new[i] = (v[i] - lam * (flux_v[i + 1] - flux_v[i])
                    + dt * J * (c_max - c[i]) * (g - (p[i + 1] - p[i]) * inv_dx / (rho * c[i])))
    # ---- pressure above the front, nodes 1…nf−1: all terms of eq. 4
    p_new[0] = p[0]
    p_new[n] = p[n]
    # advection w ∂p/∂ξ ≈ α⁺ (p_j − p_{j−1}) + α⁻ (p_{j+1} − p_j): upwind α± = max/min(w, 0),
    # centred α± = w/2; blended by a loop-invariant 0/1 weight (branch-free: vectorises)
    up = 0.0 if scheme & _P_CENTRED else 1.0
    for j in range(1, nf):
        c_node = 0.5 * (c[j - 1] + c[j])
        w = 0.5 * (v[j - 1] + v[j]) - v_bf
        half = (1.0 - up) * 0.5 * w
        advection = ((up * max(w, 0.0) + half) * (p[j] - p[j - 1])
                     + (up * min(w, 0.0) + half) * (p[j + 1] - p[j]))
        if local_diffusivity:
            diff = gamma * p[j] * k_over_eta / (1.0 - c_node)
        else:
            diff = diff_const
        p_new[j] = p[j] + dt * (-advection * inv_dx
                                - gamma * p[j] / (1.0 - c_node) * (v[j] - v[j - 1]) * inv_dx
                                + diff * (p[j + 1] - 2.0 * p[j] + p[j - 1]) * inv_dx2)
    if not diffusion_in_flowing:
        # take the diffusion back out where the packing above the front is not static
        for j in range(1, nf):
            if c[j - 1] < c_max or c[j] < c_max or v[j - 1] != 0.0 or v[j] != 0.0:
                if local_diffusivity:
                    diff = gamma * p[j] * k_over_eta / (1.0 - 0.5 * (c[j - 1] + c[j]))
                else:
                    diff = diff_const
                p_new[j] -= dt * diff * (p[j + 1] - 2.0 * p[j] + p[j - 1]) * inv_dx2
    # ---- pressure below the front, nodes nf+1…n−1: static packing (c = c_max, v = 0)
    # advected at w = −v_bf > 0 and diffusing
    w_static = -v_bf
    d_factor = gamma * k_over_eta / (1.0 - c_max)
    a_back = w_static * (0.5 + 0.5 * up)          # weights of p_j − p_{j−1}, p_{j+1} − p_j
    a_fwd = w_static * 0.5 * (1.0 - up)
    loc = 1.0 if local_diffusivity else 0.0
    # indexed from the front node through views, k ≥ 1: with p[j − 1] for j = nf + 1 + …
    # numba cannot rule out a negative index, and its wrap-around check kept the loop scalar
    q = p[nf:]
    q_new = p_new[nf:]
    for k in range(1, n - nf):
        advection = a_back * (q[k] - q[k - 1]) + a_fwd * (q[k + 1] - q[k])
        diff = loc * d_factor * q[k] + (1.0 - loc) * diff_const
        q_new[k] = q[k] + dt * (-advection * inv_dx
                                + diff * (q[k + 1] - 2.0 * q[k] + q[k - 1]) * inv_dx2)
    # ---- front node: air jump condition with the new neighbours and the new v⁺
    v_plus_new = front_state(c_new, v_new, nf, scheme)[1]
    p_new[nf] = _front_pressure(p_new, nf, dxi, v_plus_new, k_over_eta)
    # ---- diagnostics of the new state (separate branch-free reductions)
    vmax = 0.0
    vmin = 0.0
    defmax = 0.0
    deficit = 0.0
    vsum = 0.0
    for i in range(nf):
        s = c_max - c_new[i]
        deficit += s
        defmax = _fmax(defmax, s)
        vmax = _fmax(vmax, v_new[i])
        vmin = _fmin(vmin, v_new[i])
        vsum += v_new[i]
    pmin = p_new[0]
    pmax = p_new[0]
    psum = 0.0
    for j in range(n + 1):
        pmin = _fmin(pmin, p_new[j])
        pmax = _fmax(pmax, p_new[j])
        psum += p_new[j]
    # upper bound of the p–v wave speed a² = γ p J (c_max − c)/((1 − c) ρ c) over the cells
    # (every factor bounded by its extreme), cheaper than the exact maximum
    defmax_pos = max(defmax, 0.0)
    a2max = (gamma * J / rho) * pmax * defmax_pos / ((1.0 - c_max) * (c_max - defmax_pos))
    checksum = vsum + psum + deficit
    return vmax, vmin, defmax, deficit, math.sqrt(a2max), pmin, pmax, checksum


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def integrate_bubble(c_init, v_init, p_init, nf, dxi, t_end, snap_times, J, k_perm, c_max,
                     gamma, p_amb, eta, g, rho, local_diffusivity, diffusion_in_flowing,
                     safety, scheme, snap_c, snap_v, snap_p, hist):
    """Integrate the front-frame bubble model from t = 0 to ``t_end`` (explicit Euler).

    Parameters
    ----------
    c_init, v_init : (n,) initial cell particle fraction and grain velocity (m/s, down +).
    p_init : (n+1,) initial node pressure, Pa (nodes 0 and n hold p₀).
    nf : int, front node (cells < nf are above the front), 3 ≤ nf ≤ n − 3. dxi : mesh, m.
    t_end : s. snap_times : (ns,) increasing profile times, s.
    J, k_perm (m²), c_max, gamma, p_amb (Pa), eta (Pa s), g (m/s²), rho (kg/m³) : physics.
    local_diffusivity, diffusion_in_flowing : bool, see BubbleParams. safety : dt factor.
    scheme : a value of SCHEME_CODES (see :func:`euler_step`).
    snap_c, snap_v : (ns, n) and snap_p : (ns, n+1) outputs.
    hist : (m, N_HIST) output (any strides: the drivers pass the transpose of an
        (N_HIST, m) array, so that each quantity's series is contiguous), one row per
        stored state (row 0 = t = 0), columns
        H_TIME … H_DT (time s, front z m, front velocity m/s, min δp Pa, max v m/s,
        max deficit, deficit integral m, jump residual / v⁺, dt s).

    Returns
    -------
    (n_states, status) : rows of ``hist`` filled and a status code (0 = OK).
    """
    n = c_init.shape[0]
    c = c_init.copy()
    v = v_init.copy()
    p = p_init.copy()
    c_new = c.copy()
    v_new = v.copy()
    p_new = p.copy()
    flux_c = np.empty(n + 1)
    flux_v = np.empty(n + 1)
    k_over_eta = k_perm / eta
    diff_const = gamma * p_amb * k_over_eta / (1.0 - c_max)
    max_rows = hist.shape[0]
    ns = snap_times.shape[0]
    inv_dx = 1.0 / dxi

    t = 0.0
    z_front = 0.0
    k_snap = 0
    c_plus, v_plus = front_state(c, v, nf, scheme)
    v_bf = front_speed(c_plus, v_plus, c_max)
    # diagnostics of the initial state
    vmax = 0.0
    vmin = 0.0
    defmax = 0.0
    deficit = 0.0
    for i in range(nf):
        s = c_max - c[i]
        deficit += s
        defmax = max(defmax, s)
        vmax = max(vmax, v[i])
        vmin = min(vmin, v[i])
    pmin = p[0]
    pmax = p[0]
    for j in range(n + 1):
        pmin = min(pmin, p[j])
        pmax = max(pmax, p[j])
    defmax_pos = max(defmax, 0.0)
    amax = math.sqrt((gamma * J / rho) * pmax * defmax_pos
                     / ((1.0 - c_max) * (c_max - defmax_pos)))
    row = 0
    hist[0, H_TIME] = 0.0
    hist[0, H_FRONT_Z] = 0.0
    hist[0, H_FRONT_V] = v_bf
    hist[0, H_PMIN] = pmin - p_amb
    hist[0, H_VMAX] = vmax
    hist[0, H_DEFMAX] = defmax
    hist[0, H_DEFICIT] = deficit * dxi
    hist[0, H_JUMP] = jump_residual(p, nf, dxi, v_plus, k_over_eta)
    hist[0, H_DT] = 0.0
    status = _OK

    while True:
        while k_snap < ns and t >= snap_times[k_snap] - 1e-15:
            for i in range(n):
                snap_c[k_snap, i] = c[i]
                snap_v[k_snap, i] = v[i]
            for j in range(n + 1):
                snap_p[k_snap, j] = p[j]
            k_snap += 1
        if t >= t_end - 1e-15:
            break
        if row + 1 >= max_rows:
            status = _TOO_MANY_STEPS
            break
        # c⁺ must stay below c_max (else |v_bf| is unbounded) and grains must not overtake
        # the front (w⁺ < 0); w⁺ = 0 is the static limit (v ≡ 0, used by the diffusion test)
        if not (c_plus < c_max) or not (v_plus - v_bf >= 0.0):
            status = _FRONT_DEGENERATE
            break
        # ---- time step from the stability limits of the current state
        if local_diffusivity:
            diff_max = gamma * pmax * k_over_eta / (1.0 - c_max + defmax)
        else:
            diff_max = diff_const
        w_max = max(abs(vmax - v_bf), abs(vmin - v_bf))
        dt = safety / (2.0 * diff_max * inv_dx * inv_dx + (w_max + amax) * inv_dx)
        # centred advection under forward Euler needs (w + a)² dt ≤ 2 D as well (never
        # binding at the paper's parameters: 2D/(w + a)² ≈ 1 ms against dt ≈ 4 µs)
        if local_diffusivity:
            diff_min = gamma * pmin * k_over_eta / (1.0 - c_max + max(defmax, 0.0))
        else:
            diff_min = diff_const
        dt = min(dt, safety * 2.0 * diff_min / ((w_max + amax) * (w_max + amax) + 1e-300))
        target = t_end
        if k_snap < ns and snap_times[k_snap] < target:
            target = snap_times[k_snap]
        landed = False
        if t + dt >= target * (1.0 - 1e-13):
            dt = target - t
            landed = True

        vmax, vmin, defmax, deficit, amax, pmin, pmax, checksum = euler_step(
            c, v, p, v_bf, nf, dxi, dt, J, k_over_eta, c_max, gamma, p_amb, g, rho,
            diff_const, local_diffusivity, diffusion_in_flowing, scheme, flux_c, flux_v,
            c_new, v_new, p_new)
        z_front += v_bf * dt
        t = target if landed else t + dt
        c, c_new = c_new, c
        v, v_new = v_new, v
        p, p_new = p_new, p
        if not _finite(checksum, pmin, pmax):
            status = _NONFINITE
            break
        c_plus, v_plus = front_state(c, v, nf, scheme)
        v_bf = front_speed(c_plus, v_plus, c_max)
        row += 1
        hist[row, H_TIME] = t
        hist[row, H_FRONT_Z] = z_front
        hist[row, H_FRONT_V] = v_bf
        hist[row, H_PMIN] = pmin - p_amb
        hist[row, H_VMAX] = vmax
        hist[row, H_DEFMAX] = defmax
        hist[row, H_DEFICIT] = deficit * dxi
        hist[row, H_JUMP] = jump_residual(p, nf, dxi, v_plus, k_over_eta)
        hist[row, H_DT] = dt
    return row + 1, status


@njit(cache=True, parallel=True, fastmath=_FASTMATH, error_model="numpy")
def _integrate_batch(c_init, v_init, p_init, nf, dxi, t_end, snap_times, J, k_perm, c_max,
                     gamma, p_amb, eta, g, rho, local_diffusivity, diffusion_in_flowing,
                     safety, scheme, snap_c, snap_v, snap_p, series, offsets, order, rows,
                     status):
    """Run ``integrate_bubble`` for each row r of the per-run arrays in parallel (prange).

    c_init, v_init : (nr, n); p_init : (nr, n+1); J, k_perm, c_max : (nr,);
    snap_* : (nr, ns, ·); series : (N_HIST, Σm_r) the history by quantity, run r owning
    columns offsets[r]:offsets[r+1] (each run gets its own length; integrate_bubble writes
    them through the transposed view); order : (nr,) the runs in the
    order they are handed out (longest first, see :func:`run_bubble_batch`); rows, status :
    (nr,) outputs.
    """
    for q in prange(order.shape[0]):
        r = order[q]
        nrow, st = integrate_bubble(c_init[r], v_init[r], p_init[r], nf, dxi, t_end,
                                    snap_times, J[r], k_perm[r], c_max[r], gamma, p_amb,
                                    eta, g, rho, local_diffusivity, diffusion_in_flowing,
                                    safety, scheme, snap_c[r], snap_v[r], snap_p[r],
                                    series[:, offsets[r]:offsets[r + 1]].T)
        rows[r] = nrow
        status[r] = st


# ---------------------------------------------------------------------------------------
# Initial state and analysis (vectorised numpy, no loops over cells)
# ---------------------------------------------------------------------------------------
def _sech_cut(x, width, cutoff):
    """1/cosh(x/width) tapered smoothly to exactly 0 at the level ``cutoff``.

    Between the levels 100·cutoff and cutoff the tail is multiplied by a C∞ step (the
    e^{−1/s} construction), so there is no step in the data for the J closure's short-wave
    growth to feed on (see the module docstring); below ``cutoff`` it is exactly zero.
    """
    arg = np.minimum(np.abs(x) / width, 700.0)
    out = 1.0 / np.cosh(arg)
    x_hi = math.acosh(1.0 / min(100.0 * cutoff, 1.0))
    x_lo = math.acosh(1.0 / cutoff)
    if x_lo > x_hi:
        s = np.clip((arg - x_hi) / (x_lo - x_hi), 0.0, 1.0)
        with np.errstate(divide="ignore", over="ignore"):
            f_in = np.where(s < 1.0, np.exp(-1.0 / np.maximum(1.0 - s, 1e-300)), 0.0)
            f_out = np.where(s > 0.0, np.exp(-1.0 / np.maximum(s, 1e-300)), 0.0)
        out = out * f_in / (f_in + f_out)
    out[arg >= x_lo] = 0.0
    return out


def grid(params: BubbleParams):
    """Front-frame node and cell-centre coordinates ξ, m (ξ < 0 above the front).

    Returns
    -------
    xi_node : (n+1,), xi_cell : (n,), nf : int (front node index).
    """
    n, nf, dxi = params.n_cells, params.n_cells_above, params.mesh_m
    xi_node = (np.arange(n + 1) - nf) * dxi
    xi_cell = xi_node[:-1] + 0.5 * dxi
    return xi_node, xi_cell, nf


def initial_profiles(params: BubbleParams):
    """Initial c (cells), v (cells, m/s) and p (nodes, Pa) of SPEC §5.

    c = c_max − δc·sech((ξ + ξ_c)/W) and v = δv·sech((ξ + ξ_c)/W_v) above the front (cut at
    it); δp above the front follows δc pointwise under ``pressure_amplitude_rule``; below the
    front δp continues from its front value as sech(ξ/W_below). Tails under ``tail_cutoff``
    are exactly zero, boundary nodes exactly p₀.
    """
    xi_node, xi_cell, nf = grid(params)
    above_cell = xi_cell < 0.0
    shape_c = _sech_cut(xi_cell + params.profile_centre_m, params.profile_width_m,
                        params.tail_cutoff)
    shape_v = _sech_cut(xi_cell + params.profile_centre_m, params.velocity_width_m,
                        params.tail_cutoff)
    deficit = np.where(above_cell, params.deficit_amplitude * shape_c, 0.0)
    c = params.c_max - deficit
    v = np.where(above_cell, params.velocity_amplitude_m_s * shape_v, 0.0)

    # pressure: pointwise isentropic above the front (ξ ≤ 0), sech decay below
    shape_node = _sech_cut(np.minimum(xi_node, 0.0) + params.profile_centre_m,
                           params.profile_width_m, params.tail_cutoff)
    deficit_node = params.deficit_amplitude * shape_node
    c_node = params.c_max - deficit_node
    rule = params.pressure_amplitude_rule
    if rule == "consistent":
        slope = relations.isentropic_slope_consistent(c_node, params.p0_pa, params.gamma)
    elif rule == "paper":
        slope = relations.isentropic_slope_paper(c_node, params.p0_pa, params.gamma)
    else:
        slope = np.full_like(c_node, params.pressure_amplitude_pa / params.deficit_amplitude)
    dp_above = -slope * deficit_node
    dp_front = dp_above[nf]
    dp_below = dp_front * _sech_cut(np.maximum(xi_node, 0.0), params.pressure_below_width_m,
                                    params.tail_cutoff)
    dp = np.where(xi_node <= 0.0, dp_above, dp_below)
    dp[0] = 0.0
    dp[-1] = 0.0
    return c, v, params.p0_pa + dp


def _sorted_unique(x, y):
    """Sort (x, y) by x and drop repeated x (keeps interpolation well defined)."""
    step = np.diff(x)
    if np.all(step > 0):            # the usual case (the front only rises): nothing to do
        return x, y
    order = np.argsort(x, kind="stable")
    x, y = x[order], y[order]
    keep = np.concatenate(([True], np.diff(x) > 0))
    return x[keep], y[keep]


def amplification(time_s, distance_m, amplitude_pa, transient_s, definition, window_m):
    """ΔA_p/Δz, Pa/m: growth of the depression |A_p| per metre the front rises.

    Parameters
    ----------
    time_s, distance_m, amplitude_pa : (m,) time, distance travelled (upward positive) and
        |A_p| = −min δp of each stored state.
    transient_s : states with t < transient_s are ignored.
    definition : ``"fit"`` (least-squares slope), ``"max_slope"`` (signed local slope of
        largest magnitude over a ``window_m`` travel window), ``"max_abs_slope"`` (its
        magnitude) or ``"secant"``.

    Returns NaN when the front travels less than one window after the transient.
    """
    mask = time_s >= transient_s
    s, a = _sorted_unique(distance_m[mask], amplitude_pa[mask])
    if s.size < 3 or s[-1] - s[0] < window_m:
        return float("nan")
    if definition == "fit":
        # least-squares slope in closed form, about the means: np.polyfit's answer to
        # round-off, without building a Vandermonde matrix and its SVD for every run
        ds = s - s.mean()
        return float(np.dot(ds, a - a.mean()) / np.dot(ds, ds))
    if definition == "secant":
        return float((a[-1] - a[0]) / (s[-1] - s[0]))
    starts = np.arange(s[0], s[-1] - window_m + 1e-15, 0.25 * window_m)
    slopes = (np.interp(starts + window_m, s, a) - np.interp(starts, s, a)) / window_m
    steepest = float(slopes[np.argmax(np.abs(slopes))])
    return abs(steepest) if definition == "max_abs_slope" else steepest


# ---------------------------------------------------------------------------------------
# Results and drivers
# ---------------------------------------------------------------------------------------
# Top-level keys of BubbleResult.to_dict() (documented in continuum/bubble_cli.py).
RESULT_KEYS = ("params", "summary", "snapshots", "series")


@dataclass(frozen=True)
class BubbleResult:
    """Outputs of one bubble run (SI; front-frame ξ < 0 above the front, lab z = ξ + z_f).

    Attributes
    ----------
    params : BubbleParams
    xi_node_m, xi_cell_m : grid coordinates in the front frame, m.
    snapshot_times_s : (ns,) ; snapshot_front_z_m : (ns,) front position (lab, z down), m.
    pressure_pa : (ns, n+1) ; particle_fraction, grain_velocity_m_s : (ns, n).
    time_s, front_z_m, front_velocity_m_s, pressure_min_pa, velocity_max_m_s,
    deficit_max, deficit_integral_m, jump_residual_rel, dt_s : (m,) per-step history
        (state after each step; row 0 is t = 0). jump_residual_rel is
        [v⁺ − (K/η_a)(∂p/∂ξ|₊ − ∂p/∂ξ|₋)]/v⁺ (row 0: the initial profile, before the
        front node is first set).
    amplification_pa_per_m : ΔA_p/Δz under ``params.amplification_definition``.
    velocity_ratio, pressure_ratio, deficit_ratio : max over t ≥ ``params.transient_s``
        / initial value of max v, |A_p| = max −δp and max (c_max − c) (< 1: damped).
    velocity_ratio_final, pressure_ratio_final, deficit_ratio_final : the same at the
        end of the run / initial value.
    distance_m : distance the front rose, m. wall_time_s : kernel wall time, s (first
        call: includes JIT compilation or cache loading; in a batch: the batch's wall
        time divided by the number of runs).
    """

    params: BubbleParams
    xi_node_m: np.ndarray
    xi_cell_m: np.ndarray
    snapshot_times_s: np.ndarray
    snapshot_front_z_m: np.ndarray
    pressure_pa: np.ndarray
    particle_fraction: np.ndarray
    grain_velocity_m_s: np.ndarray
    time_s: np.ndarray
    front_z_m: np.ndarray
    front_velocity_m_s: np.ndarray
    pressure_min_pa: np.ndarray
    velocity_max_m_s: np.ndarray
    deficit_max: np.ndarray
    deficit_integral_m: np.ndarray
    jump_residual_rel: np.ndarray
    dt_s: np.ndarray
    amplification_pa_per_m: float
    velocity_ratio: float
    pressure_ratio: float
    deficit_ratio: float
    velocity_ratio_final: float
    pressure_ratio_final: float
    deficit_ratio_final: float
    distance_m: float
    wall_time_s: float

    @property
    def distance_series_m(self) -> np.ndarray:
        """Distance the front has risen at each stored state, m (= −z_f)."""
        return -self.front_z_m

    @property
    def pressure_growth_after_transient(self) -> float:
        """|A_p| at the end over |A_p| at ``params.transient_s`` (> 1: the dip grew)."""
        amp = -self.pressure_min_pa
        at_cut = float(np.interp(self.params.transient_s, self.time_s, amp))
        return float(amp[-1] / at_cut)

    def _distance_of_max(self, series) -> float:
        """Distance risen (m) when ``series`` reaches its largest value after the transient
        (the last state's distance when it is still growing at the end)."""
        late = self.time_s >= self.params.transient_s
        k = int(np.argmax(np.where(late, series, -np.inf)))
        return float(-self.front_z_m[k])

    def summary(self) -> dict:
        """The scalar outputs (documented keys, see bubble_cli.py)."""
        n_steps = int(self.time_s.size - 1)
        deficit0 = self.deficit_integral_m[0]
        return {
            "amplification_pa_per_m": self.amplification_pa_per_m,
            "velocity_ratio": self.velocity_ratio,
            "pressure_ratio": self.pressure_ratio,
            "deficit_ratio": self.deficit_ratio,
            "velocity_ratio_final": self.velocity_ratio_final,
            "pressure_ratio_final": self.pressure_ratio_final,
            "deficit_ratio_final": self.deficit_ratio_final,
            "velocity_max_distance_m": self._distance_of_max(self.velocity_max_m_s),
            "pressure_max_distance_m": self._distance_of_max(-self.pressure_min_pa),
            "deficit_max_distance_m": self._distance_of_max(self.deficit_max),
            "distance_m": self.distance_m,
            "front_speed_initial_m_s": float(abs(self.front_velocity_m_s[0])),
            "front_speed_final_m_s": float(abs(self.front_velocity_m_s[-1])),
            "front_speed_mean_m_s": float(self.distance_m / self.time_s[-1]),
            "front_speed_max_m_s": float(np.max(np.abs(self.front_velocity_m_s))),
            "pressure_growth_after_transient": self.pressure_growth_after_transient,
            "pressure_min_initial_pa": float(self.pressure_min_pa[0]),
            "pressure_min_final_pa": float(self.pressure_min_pa[-1]),
            "pressure_min_overall_pa": float(np.min(self.pressure_min_pa)),
            "velocity_max_m_s": float(np.max(self.velocity_max_m_s)),
            "deficit_max": float(np.max(self.deficit_max)),
            "deficit_conservation_error": float(
                np.max(np.abs(self.deficit_integral_m - deficit0)) / deficit0),
            "jump_residual_initial_rel": float(self.jump_residual_rel[0]),
            "jump_residual_max_rel": float(np.max(np.abs(self.jump_residual_rel[1:])))
            if n_steps else 0.0,
            "n_steps": n_steps,
            "dt_min_s": float(np.min(self.dt_s[1:])) if n_steps else 0.0,
            "dt_max_s": float(np.max(self.dt_s[1:])) if n_steps else 0.0,
            "wall_time_s": self.wall_time_s,
        }

    def series(self, max_points: int = 1000) -> dict:
        """Per-step history, thinned to at most ``max_points`` states (last one kept)."""
        m = self.time_s.size
        stride = max(1, int(math.ceil(m / max_points)))
        idx = np.arange(0, m, stride)
        if idx[-1] != m - 1:
            idx = np.append(idx, m - 1)
        return {
            "stride": stride,
            "time_s": self.time_s[idx].tolist(),
            "front_z_m": self.front_z_m[idx].tolist(),
            "front_velocity_m_s": self.front_velocity_m_s[idx].tolist(),
            "distance_m": (-self.front_z_m[idx]).tolist(),
            "pressure_min_pa": self.pressure_min_pa[idx].tolist(),
            "velocity_max_m_s": self.velocity_max_m_s[idx].tolist(),
            "deficit_max": self.deficit_max[idx].tolist(),
        }

    def to_dict(self, max_series_points: int = 1000) -> dict:
        """JSON-ready dict with the stable keys ``params``, ``summary``, ``snapshots``,
        ``series`` (documented in continuum/bubble_cli.py)."""
        return {
            "params": self.params.to_dict(),
            "summary": self.summary(),
            "snapshots": {
                "time_s": self.snapshot_times_s.tolist(),
                "front_z_m": self.snapshot_front_z_m.tolist(),
                "xi_node_m": self.xi_node_m.tolist(),
                "xi_cell_m": self.xi_cell_m.tolist(),
                "pressure_pa": self.pressure_pa.tolist(),
                "particle_fraction": self.particle_fraction.tolist(),
                "grain_velocity_m_s": self.grain_velocity_m_s.tolist(),
            },
            "series": self.series(max_series_points),
        }


def _estimate_rows(params: BubbleParams) -> int:
    """History rows to allocate: the steps at the diffusion limit + advection, + margin.

    A run that needs more is re-run with a larger buffer, so this only has to be right
    most of the time.
    """
    diff_rate = 2.0 * params.diffusivity_m2_s / params.mesh_m ** 2
    adv_rate = 20.0 / params.mesh_m        # ~ the largest w + a of the default sweeps, m/s
    dt = params.safety_factor / (diff_rate + adv_rate)
    rows = int(1.2 * params.duration_s / dt) + len(params.snapshot_times_s) + 64
    return min(rows, params.max_steps + 1)


def _finish(params, h, snap_c, snap_v, snap_p, wall):
    """Build a BubbleResult from one run's raw kernel outputs (``h``: (N_HIST, rows), the
    history by quantity; its rows become the result's series without a copy)."""
    xi_node, xi_cell, _ = grid(params)
    t = h[H_TIME]
    zf = h[H_FRONT_Z]
    snap_t = np.asarray(params.snapshot_times_s)
    amp = -h[H_PMIN]
    late = t >= params.transient_s
    ampl = amplification(t, -zf, amp, params.transient_s, params.amplification_definition,
                         params.slope_window_m)
    vmax, defmax = h[H_VMAX], h[H_DEFMAX]
    return BubbleResult(
        params=params, xi_node_m=xi_node, xi_cell_m=xi_cell,
        snapshot_times_s=snap_t, snapshot_front_z_m=np.interp(snap_t, t, zf),
        pressure_pa=snap_p, particle_fraction=snap_c, grain_velocity_m_s=snap_v,
        time_s=t, front_z_m=zf, front_velocity_m_s=h[H_FRONT_V],
        pressure_min_pa=h[H_PMIN], velocity_max_m_s=vmax,
        deficit_max=defmax, deficit_integral_m=h[H_DEFICIT],
        jump_residual_rel=h[H_JUMP], dt_s=h[H_DT],
        amplification_pa_per_m=ampl,
        velocity_ratio=float(np.max(vmax[late]) / vmax[0]),
        pressure_ratio=float(np.max(amp[late]) / amp[0]),
        deficit_ratio=float(np.max(defmax[late]) / defmax[0]),
        velocity_ratio_final=float(vmax[-1] / vmax[0]),
        pressure_ratio_final=float(amp[-1] / amp[0]),
        deficit_ratio_final=float(defmax[-1] / defmax[0]),
        distance_m=float(-zf[-1]), wall_time_s=wall)


def _raise_status(params, status):
    raise SimulationError(f"bubble run J={params.J!r}, K={params.permeability_m2!r} m², "
                          f"c_max={params.c_max!r}: {_STATUS_TEXT[int(status)]}")


def run_bubble(params: BubbleParams | None = None) -> BubbleResult:
    """Run one bubble (SPEC §5) and return its :class:`BubbleResult`.

    Raises
    ------
    SimulationError
        On blow-up, a degenerate front, or more than ``params.max_steps`` steps.
    """
    params = BubbleParams() if params is None else params
    if not isinstance(params, BubbleParams):
        raise ParameterError("params", type(params).__name__, "a BubbleParams instance")
    c0, v0, p0 = initial_profiles(params)
    n, nf = params.n_cells, params.n_cells_above
    snap_t = np.asarray(params.snapshot_times_s, dtype=float)
    ns = snap_t.size
    rows_alloc = _estimate_rows(params)
    while True:
        series = np.empty((N_HIST, rows_alloc))     # history by quantity (see _finish)
        snap_c = np.empty((ns, n))
        snap_v = np.empty((ns, n))
        snap_p = np.empty((ns, n + 1))
        start = time.perf_counter()
        rows, status = integrate_bubble(
            c0, v0, p0, nf, params.mesh_m, params.duration_s, snap_t, params.J,
            params.permeability_m2, params.c_max, params.gamma, params.p0_pa,
            params.air_viscosity_pa_s, params.gravity_m_s2, params.grain_density_kg_m3,
            params.diffusivity_mode == "local", params.diffusion_in_flowing_region,
            params.safety_factor, SCHEME_CODES[params.advection_scheme],
            snap_c, snap_v, snap_p, series.T)
        wall = time.perf_counter() - start
        if status == _TOO_MANY_STEPS and rows_alloc < params.max_steps + 1:
            rows_alloc = min(4 * rows_alloc, params.max_steps + 1)
            continue
        break
    if status != _OK:
        _raise_status(params, status)
    return _finish(params, series[:, :rows], snap_c, snap_v, snap_p, wall)


_BATCH_VARYING = ("J", "permeability_m2", "c_max")


def run_bubble_batch(params_list) -> list:
    """Run many bubbles in parallel on all cores (numba prange over runs).

    The runs are handed to the threads one at a time, longest first by their step
    estimate, so the threads finish together although the runs differ in length several
    times; each run's result does not depend on the thread or the order.

    The parameter sets may differ only in ``J``, ``permeability_m2`` and ``c_max`` (what
    the sweeps vary; the grid and time axis are shared); anything else raises
    ParameterError. Runs needing more history rows than allocated are re-run alone.
    Returns a list of :class:`BubbleResult` in input order; their per-step series are views
    into one buffer of the batch (kept while any of the results is).
    """
    params_list = list(params_list)
    if not params_list:
        return []
    base = params_list[0]
    for k, prm in enumerate(params_list):
        if not isinstance(prm, BubbleParams):
            raise ParameterError(f"params_list[{k}]", type(prm).__name__, "BubbleParams")
        for f in dataclasses.fields(BubbleParams):
            if f.name in _BATCH_VARYING:
                continue
            if getattr(prm, f.name) != getattr(base, f.name):
                raise ParameterError(f"params_list[{k}].{f.name}", getattr(prm, f.name),
                                     f"the batch's common value {getattr(base, f.name)!r} "
                                     f"(only {', '.join(_BATCH_VARYING)} may vary)")
    nr = len(params_list)
    n, nf = base.n_cells, base.n_cells_above
    snap_t = np.asarray(base.snapshot_times_s, dtype=float)
    ns = snap_t.size
    # the initial state depends on c_max alone of the varying fields: once per value
    by_c_max = {}
    for prm in params_list:
        if prm.c_max not in by_c_max:
            by_c_max[prm.c_max] = initial_profiles(prm)
    inits = [by_c_max[prm.c_max] for prm in params_list]
    c0 = np.stack([i[0] for i in inits])
    v0 = np.stack([i[1] for i in inits])
    p0 = np.stack([i[2] for i in inits])
    rows_alloc = np.array([_estimate_rows(prm) for prm in params_list], dtype=np.int64)
    offsets = np.concatenate(([0], np.cumsum(rows_alloc))).astype(np.int64)
    # by quantity, so that each result's series are contiguous rows of this one buffer
    series = np.empty((N_HIST, int(offsets[-1])))
    snap_c = np.empty((nr, ns, n))
    snap_v = np.empty((nr, ns, n))
    snap_p = np.empty((nr, ns, n + 1))
    rows = np.zeros(nr, dtype=np.int64)
    status = np.zeros(nr, dtype=np.int64)
    # Load balance: the runs differ in length several times (the step count follows D/dξ²,
    # i.e. K), so they are handed out one at a time (chunk size 1), longest first by the
    # step estimate: a thread that finishes early takes the next run instead of idling
    # behind a static split of the index range (the longest-processing-time rule).
    order = np.argsort(-rows_alloc, kind="stable").astype(np.int64)
    start = time.perf_counter()
    with numba.parallel_chunksize(1):
        _integrate_batch(c0, v0, p0, nf, base.mesh_m, base.duration_s, snap_t,
                         np.array([prm.J for prm in params_list], dtype=float),
                         np.array([prm.permeability_m2 for prm in params_list], dtype=float),
                         np.array([prm.c_max for prm in params_list], dtype=float),
                         base.gamma, base.p0_pa, base.air_viscosity_pa_s, base.gravity_m_s2,
                         base.grain_density_kg_m3, base.diffusivity_mode == "local",
                         base.diffusion_in_flowing_region, base.safety_factor,
                         SCHEME_CODES[base.advection_scheme], snap_c, snap_v, snap_p,
                         series, offsets, order, rows, status)
    wall = (time.perf_counter() - start) / nr
    results = []
    for r, prm in enumerate(params_list):
        if status[r] == _TOO_MANY_STEPS and rows_alloc[r] < prm.max_steps + 1:
            results.append(run_bubble(prm))
            continue
        if status[r] != _OK:
            _raise_status(prm, status[r])
        results.append(_finish(prm, series[:, offsets[r]:offsets[r] + rows[r]],
                               snap_c[r], snap_v[r], snap_p[r],
                               wall))
    return results
