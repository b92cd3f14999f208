"""Ahead-of-time compiled coupling kernels (coupling/native.py): the same numbers as the numba
JIT, bit for bit, and a coupled DEM worker that never imports numba (the memory target of
issue 4: numba + LLVM are ≈ 125 MiB of a worker's resident memory)."""
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from coupling import native

ROOT = Path(__file__).resolve().parents[2]
BINNING = "coupling._kernels_binning"
AIR = "coupling._kernels_air"
REFRESH = "coupling._kernels_refresh"


def _beads(n, length_m, seed, r_lo=75e-6, r_hi=100e-6):
    """Random beads in LIGGGHTS layout, z up, x,v as the engine's (n, 3) arrays."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2e-3, 2e-3, (n, 3))
    x[:, 2] = rng.uniform(-2 * r_hi, length_m + 2 * r_hi, n)   # some beads stick out of the column
    v = rng.normal(0.0, 0.1, (n, 3))
    r = rng.uniform(r_lo, r_hi, n)
    return x, v, r


def _pair(module, name, variant):
    fn = native.native_function(module, name, variant)
    assert fn is not None, f"native {name}[{variant}] missing: build failed? (stderr warned)"
    return fn, native.jit_function(module, name)


def _same(a, b):
    if isinstance(a, tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    assert np.array_equal(a, b), f"max |diff| {np.max(np.abs(a - b))}"


def _layouts(x, v, r):
    """(C-contiguous arrays, the same values in strided views) — both native variants."""
    big_x = np.zeros((x.shape[0], 5))
    big_x[:, 1:4] = x
    big_v = np.zeros((x.shape[0], 4))
    big_v[:, :3] = v
    big_r = np.zeros((x.shape[0], 2))
    big_r[:, 0] = r
    strided = (big_x[:, 1:4], big_v[:, :3], big_r[:, 0])
    assert not any(a.flags.c_contiguous for a in strided)
    return (x, v, r), strided


def test_extension_is_built_with_every_kernel():
    module = native.native_module()
    assert module is not None, "the AOT build failed (see the stderr warning)"
    assert native.extension_path().exists()
    for source in (BINNING, AIR, REFRESH):
        src = __import__(source, fromlist=["NATIVE_SIGNATURES"])
        for name, sigs in src.NATIVE_SIGNATURES.items():
            for i in range(len(sigs)):
                assert native.native_function(source, name, i) is not None, (name, i)


@pytest.mark.parametrize("variant", [0, 1])
def test_binning_kernels_native_equal_jit_bitwise(variant):
    n, length, nb = 30_000, 20e-3, 38
    h = length / nb
    x, v, r = _beads(n, length, seed=3 + variant)
    x, v, r = _layouts(x, v, r)[variant]
    for name in ("bin_particles", "bin_particles_and_faces"):
        nat, jit = _pair(BINNING, name, variant)
        s1, l1 = np.empty(n, dtype=np.intp), np.empty(n)
        s2, l2 = np.empty(n, dtype=np.intp), np.empty(n)
        _same(nat(x, v, r, length, h, nb, s1, l1), jit(x, v, r, length, h, nb, s2, l2))
        _same(s1, s2)
        _same(l1, l2)
    slot, lower = np.empty(n, dtype=np.intp), np.empty(n)
    native.jit_function(BINNING, "bin_particles")(x, v, r, length, h, nb, slot, lower)
    nat, jit = _pair(BINNING, "face_fluxes", variant)
    _same(nat(slot, lower, x, v, r, length, h, nb), jit(slot, lower, x, v, r, length, h, nb))

    rng = np.random.default_rng(7)
    coef_a, coef_b = rng.normal(0, 1e6, nb), rng.uniform(0, 1e7, nb)
    if variant == 1:     # the hook's case: the explicit force is the z column of an (n, 3) field
        out = [np.zeros((n, 3))[:, 2] for _ in range(4)]
    else:
        out = [np.zeros(n) for _ in range(4)]
    nat, jit = _pair(BINNING, "split_to_particles", variant)
    nat(slot, lower, r, coef_a, coef_b, out[0], out[1])
    jit(slot, lower, r, coef_a, coef_b, out[2], out[3])
    _same(out[0], out[2])
    _same(out[1], out[3])
    assert np.any(out[0] != 0.0)

    # beads larger than a bin: the general kernels
    xg, vg, rg = _beads(2000, length, seed=11, r_lo=0.4e-3, r_hi=0.9e-3)
    xg, vg, rg = _layouts(xg, vg, rg)[variant]
    nat, jit = _pair(BINNING, "max_two_bins", variant)
    assert nat(rg, h) is jit(rg, h) is False
    assert nat(r, h) is jit(r, h) is True
    nat, jit = _pair(BINNING, "bin_particles_general", variant)
    _same(nat(xg, vg, rg, length, h, nb), jit(xg, vg, rg, length, h, nb))
    out = [np.zeros(2000) for _ in range(4)]
    nat, jit = _pair(BINNING, "split_to_particles_general", variant)
    nat(xg, rg, length, h, coef_a, coef_b, out[0], out[1])
    jit(xg, rg, length, h, coef_a, coef_b, out[2], out[3])
    _same(out[0], out[2])
    _same(out[1], out[3])

    nat, jit = _pair(BINNING, "cap_volume", 0)
    for t in (-1e-4, 0.0, 3e-5, 1e-4, 2e-4, 5e-4):
        assert nat(t, 1e-4) == jit(t, 1e-4)


@pytest.mark.parametrize("variant", [0, 1])
@pytest.mark.parametrize("ends", [(0, 1), (1, 0), (0, 0), (1, 1)])
def test_air_kernels_native_equal_jit_bitwise(variant, ends):
    n, h = 40, 0.5e-3
    rng = np.random.default_rng(17)
    phi = 1.0 - (0.55 + 0.05 * rng.random(n))
    rho_ref = 1.2
    mass = rho_ref * phi * h * (1.0 + 0.01 * rng.standard_normal(n))
    w = 0.01 * rng.standard_normal(n + 1)
    k = 1e-11 * (1.0 + rng.random(n))
    arrays = [mass, phi, w, k]
    if variant == 1:
        arrays = [np.repeat(a, 2)[::2] for a in arrays]          # strided copies
        assert not arrays[0].flags.c_contiguous
    top, bot = ends
    args = (*arrays, 1.28e-6, h, 1.8e-5, 1.4, 101325.0, rho_ref, top, 101325.0, bot, 100900.0, 4)
    nat, jit = _pair(AIR, "air_step", variant)
    _same(nat(*args), jit(*args))
    nat, jit = _pair(AIR, "face_gradients", variant)
    _same(nat(arrays[0], 101325.0, 101000.0, h), jit(arrays[0], 101325.0, 101000.0, h))


def test_public_names_dispatch_to_native_and_fall_back_to_jit():
    """coupling.binning's names take the native path for the engine's types and give the JIT
    result (numba imported on demand) for anything else, e.g. float32 radii."""
    from coupling.binning import bin_particles, split_to_particles

    n, length, nb = 500, 5e-3, 10
    h = length / nb
    x, v, r = _beads(n, length, seed=5)
    slot, lower = np.empty(n, dtype=np.intp), np.empty(n)
    got = bin_particles(x, v, r, length, h, nb, slot, lower)
    _same(got, native.native_function(BINNING, "bin_particles", 0)(
        x, v, r, length, h, nb, np.empty(n, dtype=np.intp), np.empty(n)))
    assert bin_particles.__doc__.startswith("Particle volume and volume-weighted")
    assert bin_particles.__module__ == "coupling.binning"
    r32 = r.astype(np.float32)
    got32 = bin_particles(x, v, r32, length, h, nb, slot, lower)
    _same(got32, native.jit_function(BINNING, "bin_particles")(
        x, v, r32, length, h, nb, np.empty(n, dtype=np.intp), np.empty(n)))
    # a read-only output must not be written behind numpy's back by the native path
    out_ro = np.zeros(n)
    out_ro.flags.writeable = False
    with pytest.raises(Exception):
        split_to_particles(slot, lower, r, np.ones(nb), np.ones(nb), np.zeros(n), out_ro)
    assert np.all(out_ro == 0.0)


_WORKER_SEQUENCE = textwrap.dedent("""
    import json, sys
    # what a coupled DEM worker imports (dem/worker.py → dem/run.py → the [air] hook)
    import dem.worker, dem.run, dem.engine, dem.config, dem.deck, dem.hooks, dem.checkpoint
    import coupling.hook, coupling.instruments, coupling.params
    import numpy as np
    from coupling.air import AirColumn
    from coupling.binning import (bin_fields, bin_particles_and_faces, bin_particles_general,
                                  max_two_bins)
    from coupling.forces import check_coupling_interval
    from coupling.hook import air_bin_and_refresh, air_refresh
    from coupling.params import AirParams

    # AirCoupling's per-refresh sequences on 30k beads: MPI's (_bin, then one fused
    # air_refresh), one rank's (air_bin_and_refresh, on copies of the state), and the general
    # binning's (beads larger than a bin)
    rng = np.random.default_rng(1)
    n, length, nb = 30000, 20e-3, 38
    h, area = length / nb, np.pi * 2.5e-3 ** 2
    x = rng.uniform(-1e-3, 1e-3, (n, 3)); x[:, 2] = rng.uniform(0, length, n)
    v = rng.normal(0, 0.05, (n, 3)); r = rng.uniform(75e-6, 100e-6, n)
    force = np.zeros((n, 3)); ksl = np.zeros(n)
    slot, lower = np.empty(n, dtype=np.intp), np.empty(n)
    c, vbar, w, grad, ones = np.zeros(nb), np.zeros(nb), np.zeros(nb + 1), np.zeros(nb), np.ones(nb + 1)
    params = AirParams()
    col = None
    for step in range(5):
        assert max_two_bins(r, h)
        vol, mom, a_face, f_face = bin_particles_and_faces(x, v, r, length, h, nb, slot, lower)
        bin_fields(vol, mom, a_face, f_face, 1, 0, area * h, area, ones[:nb], ones, c, vbar, w)
        if col is None:
            col = AirColumn(params, nb, c, bin_width_m=h)
            check_coupling_interval(c, col.permeability_m2, params.viscosity_pa_s, 1e-6, 1)
        substeps = np.full((3, 1), col.bot_p_pa)
        for two, out_a in ((1, force[:, 2]), (0, force[:, 2].copy())):
            assert air_refresh(1e-6, substeps, col.bot_p_pa, c, vbar, w, 1, *col.kernel_state(),
                               grad, x, r, slot, lower, two, length, out_a, ksl) > 0
        for out_a in (force[:, 2].copy(), force.copy()[:, 2]):     # compiled / implicit fix
            state = [a.copy() if isinstance(a, np.ndarray) else a for a in col.kernel_state()]
            assert air_bin_and_refresh(v, 0, area * h, area, np.zeros(1), 1e-6,
                                       substeps.copy(), col.bot_p_pa, c.copy(), vbar.copy(),
                                       w.copy(), 1, *state, grad.copy(), x, r, slot.copy(),
                                       lower.copy(), 1, length, out_a, ksl.copy()) > 0
        col.step(1e-6, c, vbar, w)
        col.top_volume_flux_m_s(); col.superficial_air_flux_m_s(); col.cell_pressure_gradient()
        vol_g, mom_g = bin_particles_general(x, v, r, length, h, nb)
        x[:, 2] -= v[:, 2] * 1e-6
    print(json.dumps({"numba": "numba" in sys.modules, "llvmlite": "llvmlite" in sys.modules,
                      "force_n": float(np.sum(force[:, 2]))}))
""")


def test_coupled_worker_sequence_does_not_import_numba():
    native.ensure_built()            # build (once) outside the probed process
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", _WORKER_SEQUENCE], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out == {"numba": False, "llvmlite": False, "force_n": out["force_n"]}
    assert np.isfinite(out["force_n"])
    assert "WARNING" not in proc.stderr


@pytest.mark.engine
def test_real_coupled_dem_worker_runs_without_numba(tmp_path):
    """dem's real run path (LIGGGHTS in a worker, the [air] hook refreshing every step): the
    worker process never imports numba or llvmlite and runs the AOT extension."""
    from validation.sections import config_from_mapping, run_section

    assert native.ensure_built() is not None
    cfg = config_from_mapping({
        "geometry": {"section_length_m": 2e-3},
        "protocol": {"static_s": 2e-5, "flow_s": 2e-5, "settle_min_s": 0.002,
                     "settle_check_s": 1e-3, "settle_velocity_m_s": 0.05},
        "output": {"snapshot_interval_s": 0.0},
        "air": {"permeability_scale": 0.01},
    })
    summary = run_section(cfg, tmp_path / "run", cache_dir=tmp_path / "cache",
                          hook_paths=("coupling.native:WorkerImports",))
    assert summary["air"]["n_refresh"] >= 20
    imports = summary["worker_imports"]
    assert imports["numba"] is False and imports["llvmlite"] is False
    assert imports["native_extension"] == native.extension_path().name.split(".", 1)[0]


_USE_KERNELS = textwrap.dedent("""
    import sys
    import numpy as np
    from coupling.binning import bin_particles, max_two_bins
    from coupling.air import face_gradients
    x = np.zeros((3, 3)); x[:, 2] = [1e-3, 2e-3, 3e-3]
    r = np.full(3, 1e-4)
    vol, _ = bin_particles(x, np.zeros((3, 3)), r, 4e-3, 1e-3, 4, np.empty(3, dtype=np.intp), np.empty(3))
    assert max_two_bins(r, 1e-3)
    face_gradients(np.ones(4), 1.0, 1.0, 1e-3)
    print(repr(float(vol.sum())), "numba" in sys.modules)
""")


def test_failed_build_falls_back_to_jit_with_one_warning(tmp_path):
    """No working C compiler (CC=/bin/false): the kernels still run (numba JIT), stderr carries
    ONE warning saying memory is higher, and the failure is remembered, not retried."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), GRANPIPE_NATIVE_CACHE=str(tmp_path / "native"),
               CC="/bin/false", CXX="/bin/false")
    runs = [subprocess.run([sys.executable, "-c", _USE_KERNELS], env=env, cwd=ROOT,
                           capture_output=True, text=True, timeout=600) for _ in range(2)]
    for proc in runs:
        assert proc.returncode == 0, proc.stderr
        total, numba_loaded = proc.stdout.split()
        assert float(total) == pytest.approx(3 * 4 / 3 * np.pi * 1e-12, rel=1e-14)
        assert numba_loaded == "True"
        assert proc.stderr.count("WARNING") == 1, proc.stderr
        assert "memory" in proc.stderr and "--rebuild" in proc.stderr
    assert "compiling the coupling kernels" in runs[0].stderr
    assert "compiling the coupling kernels" not in runs[1].stderr      # failure remembered
    assert list((tmp_path / "native").glob("*.failed"))
    assert not list((tmp_path / "native").glob("*.so"))
    assert not list((tmp_path / "native").glob(".build-*"))            # no leftovers


def test_concurrent_first_uses_build_once_atomically(tmp_path):
    """Two processes needing the kernels at once in an empty cache: one builds (under a lock),
    the other waits and loads the same file; both run natively."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), GRANPIPE_NATIVE_CACHE=str(tmp_path / "native"))
    procs = [subprocess.Popen([sys.executable, "-c", _USE_KERNELS], env=env, cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
        assert out.split()[1] == "False", err            # numba never imported
        assert "WARNING" not in err
    built = list((tmp_path / "native").glob("granpipe_native_*.so"))
    assert len(built) == 1
    info = json.loads(built[0].with_name(built[0].name.split(".", 1)[0] + ".json").read_text())
    assert info["build_key"] in built[0].name
    assert not list((tmp_path / "native").glob(".build-*"))
