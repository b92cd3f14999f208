"""The hook's MPI path: bins summed over ranks (mpi4py) give the same air and forces as one rank.

Runs ``mpirun -np 2`` on a script where each rank owns half of a synthetic bead set (as
LIGGGHTS' domain decomposition along z would give it) behind a minimal engine stand-in exposing
the views the hook uses; rank 0 compares with the single-process result on all beads.
LIGGGHTS itself is not needed for this part (the 2-rank LIGGGHTS decomposition is dem's).
"""
import json
import re
import shutil
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent('''
    import json, sys
    import numpy as np
    from mpi4py import MPI
    from dem.config import config_from_mapping
    from coupling.hook import AirCoupling, column_geometry
    from coupling.params import AirParams

    class Engine:
        def __init__(self, x, v, r, ids, comm):
            self.x, self.v, self.r, self.i, self.comm = x, v, r, ids, comm
            self.fields = {"dragforce": np.zeros((len(r), 3)), "Ksl": np.zeros(len(r))}
            self.dt_s = 1.28e-6
        def positions(self): return self.x
        def velocities(self): return self.v
        def radii(self): return self.r
        def ids(self): return self.i
        def extract_fix_peratom(self, name): return self.fields[name]
        def extract_fix_peratom_array(self, name, ncol): return self.fields[name]
        def allreduce_sum(self, value):
            if self.comm is None: return value
            if np.isscalar(value): return self.comm.allreduce(value, op=MPI.SUM)
            out = np.empty_like(value); self.comm.Allreduce(np.ascontiguousarray(value), out, op=MPI.SUM)
            return out

    cfg = config_from_mapping({"geometry": {"section_length_m": 5e-3}})
    z_top, z_bot, radius, _ = column_geometry(cfg)
    rng = np.random.default_rng(3)
    n = 6000
    x = np.zeros((n, 3)); x[:, 2] = rng.uniform(z_bot - 3e-4, z_top + 3e-4, n)
    v = rng.normal(0, 0.05, (n, 3)); r = rng.uniform(75e-6, 100e-6, n); ids = np.arange(1, n + 1)
    params = AirParams(permeability_scale=0.01)

    def drive(engine):
        hook = AirCoupling(params, cfg, record=False)
        hook.track_total_force = True
        hook.start(engine, 0.0, "/tmp")
        for k in range(1, 21):
            engine.x[:, 2] += engine.v[:, 2] * engine.dt_s
            hook.after_steps(engine, k, k * engine.dt_s)
        return hook

    comm = MPI.COMM_WORLD
    rank, size = comm.Get_rank(), comm.Get_size()
    lower_half = x[:, 2] < 0.5 * (z_top + z_bot)          # decomposition along z
    # case "large": one bead wider than a bin in the lower half only, so each rank on its own
    # would choose a different binning kernel (two-bin vs general)
    r_large = r.copy(); r_large[np.flatnonzero(lower_half)[0]] = 0.6 * params.bin_width_m
    for case, radii in (("uniform", r), ("large", r_large)):
        mine = lower_half if rank == 0 else ~lower_half
        par = drive(Engine(x[mine].copy(), v[mine].copy(), radii[mine].copy(), ids[mine], comm))
        if rank == 0:
            ser = drive(Engine(x.copy(), v.copy(), radii.copy(), ids, None))
            out = {"case": case, "size": size, "two_bins": par._two_bins,
                   "p_max_diff": float(np.max(np.abs(par.column.pressure_pa - ser.column.pressure_pa))),
                   "p_dev": float(np.max(np.abs(ser.column.pressure_pa - 1e5))),
                   "c_max_diff": float(np.max(np.abs(par.c - ser.c))),
                   "force_par": par.last_total_force_up_n, "force_ser": ser.last_total_force_up_n}
            print("RESULT " + json.dumps(out))
''')


@pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")
def test_two_ranks_agree_with_one(tmp_path):
    script = tmp_path / "mpi_hook.py"
    script.write_text(SCRIPT)
    proc = subprocess.run(["mpirun", "--allow-run-as-root", "--oversubscribe", "-np", "2",
                           sys.executable, str(script)], capture_output=True, text=True,
                          timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = [json.loads(m) for m in re.findall(r"RESULT (\{.*?\})", proc.stdout)]
    assert [r["case"] for r in results] == ["uniform", "large"], proc.stdout[-2000:]
    assert [r["two_bins"] for r in results] == [True, False]   # one choice on every rank
    for res in results:
        assert res["size"] == 2
        assert res["p_dev"] > 1e-3                          # the air did respond to the grains
        assert res["p_max_diff"] <= 1e-9 * 1e5
        assert res["c_max_diff"] <= 1e-13
        # net force ≈ 0 here (both ends at p0); agreement to round-off of the bead forces (~1e-8 N)
        assert abs(res["force_par"] - res["force_ser"]) < 1e-16
