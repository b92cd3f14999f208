"""The continuum twin of a DEM section (validation/twin.py): its parameters mirror the run's
config and fields, its cycles are read like the DEM's, and the CLI refuses bad input."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from continuum.fields import Fields, save_fields
from continuum.tube import TubeParams
from continuum.validate import ParameterError
from validation.twin import (TwinSetup, compare_twin, cycle_measures, run_twin, static_response,
                             twin_setup)

FORCING = {"outlet_forcing": "square", "outlet_amplitude_pa": 45.0, "outlet_offset_pa": 30.0,
           "outlet_period_s": 0.02, "outlet_duty": 0.5, "outlet_phase": 0.5}
CONFIG = {"geometry": {"aperture_m": 1.5e-3, "section_length_m": 4e-3},
          "air": {"permeability": "carman_kozeny", "permeability_scale": 1.0, "p0_pa": 1e5,
                  "gamma": 1.4, "grain_diameter_m": 175e-6, "viscosity_pa_s": 1.85e-5,
                  "column_bottom": "aperture", **FORCING}}


def _dem_like_fields(c_static=0.58, nz=10, bin_m=5.25e-4, t_open=0.01, nt=60, dt=2e-5):
    """A plugged record (static c, p₀) ending at the opening: what the twin's set-up reads."""
    time = np.arange(nt) * dt + t_open - 0.5 * nt * dt
    z = (np.arange(nz) + 0.5) * bin_m
    c = np.full((nt, nz), c_static)
    c[:, 0] = 0.3          # the loose top bin is not bed
    return Fields(time_s=time, z_m=z, particle_fraction=c, grain_velocity_m_s=np.zeros((nt, nz)),
                  pressure_pa=np.full((nt, nz), 1e5), probe_z_m=np.array([1e-3, 2.6e-3, 4e-3]),
                  outlet_open_time_s=t_open, bin_width_m=bin_m, p0_pa=1e5, tube_radius_m=1.5e-3,
                  grain_density_kg_m3=2500.0, section_length_m=4e-3, outlet_z_m=4e-3,
                  extra={"aperture_z_m": np.float64(nz * bin_m),
                         "regime_number": np.float64(0.12)})


def test_twin_parameters_mirror_the_run():
    fields = _dem_like_fields()
    s = twin_setup(fields, CONFIG, J=12.5, j_source="test")
    p = s.params
    assert p.tube_length_m == pytest.approx(4e-3)                 # the cylinder, above the cone
    assert p.dz_m * s.cells_per_bin == pytest.approx(5e-4)        # the DEM's bins, ≤ L/8
    assert s.n_bins == 8
    # the cone as the orifice: its height, and the area giving its Darcy resistance h R/(δ/2)
    assert p.orifice_length_m == pytest.approx(10 * 5.25e-4 - 4e-3)
    assert p.orifice_area_fraction == pytest.approx(0.5)
    assert s.column_length_m == pytest.approx(10 * 5.25e-4)
    assert p.outlet_aperture_m == 1.5e-3 and p.outlet_law == "air"
    for key, value in FORCING.items():
        assert getattr(p, key) == value, key
    assert p.c_max == pytest.approx(0.58)                         # the static bed, not the top bin
    assert p.mobility_prefactor == 12.5 and p.permeability_m2 is None
    assert p.permeability_scale == 1.0 and p.p0_pa == 1e5
    assert s.regime_number == pytest.approx(0.12)
    assert s.duration_s == pytest.approx(fields.time_s[-1] - 0.01)
    # the forcing the twin imposes is the DEM's δp(t)
    assert p.outlet_pressure_pa(np.array([0.005, 0.015])) - 1e5 == pytest.approx([-15.0, 75.0])
    # fixed K and a scale carry over
    fixed = {**CONFIG, "air": {**CONFIG["air"], "permeability": "fixed",
                               "permeability_m2": 2e-12, "permeability_scale": 0.01}}
    p2 = twin_setup(fields, fixed, J=1.0).params
    assert p2.permeability_m2 == 2e-12 and p2.permeability_scale == 0.01
    # constant end pressures: the outlet's shifts the forcing, the top's is the hopper's
    ends = {**CONFIG, "air": {**CONFIG["air"], "bottom_pressure_pa": 1e5 + 10.0,
                              "top_pressure_pa": 1e5 - 5.0}}
    p3 = twin_setup(fields, ends, J=1.0).params
    assert p3.outlet_offset_pa == 40.0 and p3.hopper_pressure_pa == 1e5 - 5.0
    still = {**CONFIG, "air": {"bottom_pressure_pa": 1e5 + 10.0}}
    p4 = twin_setup(fields, still, J=1.0).params
    assert p4.outlet_pressure_pa(np.array([0.0, 0.3])) == pytest.approx([1e5 + 10.0] * 2)


def test_the_dems_arch_stages_hold_the_twins_outlet():
    # a run of three releases (dem's protocol.releases): each closing of the outlet to the next
    # opening, and the last closing to the end, hold the twin's outlet, on its clock (s since
    # the first opening); a run that never closed holds nothing
    fields = _dem_like_fields()
    assert twin_setup(fields, CONFIG, J=1.0).params.outlet_held_s == ()
    summary = {"outlet_open_times_s": [0.01, 0.05, 0.09],
               "outlet_close_times_s": [0.03, 0.07, 0.11]}
    p = twin_setup(fields.replace(summary=summary), CONFIG, J=1.0).params
    assert len(p.outlet_held_s) == 3
    for (a, b), (a0, b0) in zip(p.outlet_held_s, [(0.02, 0.04), (0.06, 0.08), (0.10, math.inf)]):
        assert a == pytest.approx(a0) and b == pytest.approx(b0)


@pytest.mark.parametrize("bad", [{"J": -1.0}, {"config": {"air": CONFIG["air"]}},
                                 {"config": {"geometry": CONFIG["geometry"]}},
                                 {"config": {**CONFIG, "air": {**CONFIG["air"],
                                                               "bottom_boundary": "closed"}}}])
def test_twin_setup_refuses_what_it_cannot_mirror(bad):
    fields = _dem_like_fields()
    with pytest.raises(ParameterError):
        twin_setup(fields, bad.get("config", CONFIG), J=bad.get("J", 10.0))


def _twin_as_run(tmp_path, J=10.0, duration_s=0.05):
    """A run directory whose 'DEM' record is itself a twin: comparing it with its own twin
    must find the same cycles."""
    base = _dem_like_fields()
    p = TubeParams(tube_length_m=10 * 5.25e-4, cell_size_m=5.25e-4, mobility_prefactor=J,
                   c_max=0.58, outlet_aperture_m=1.5e-3, **FORCING)
    setup = TwinSetup(params=p, j=J, j_source="t", c_max_source="t",
                      column_length_m=p.tube_length_m, outlet_open_time_s=0.01,
                      duration_s=duration_s, sample_interval_s=2e-5, regime_number=0.12,
                      permeability_model="carman_kozeny")
    _, f = run_twin(setup, base)
    run = tmp_path / "run"
    save_fields(run, f)
    summary = {"air": {"params": {**CONFIG["air"]}}}
    (run / "summary.json").write_text(json.dumps(summary))
    (run / "config.toml").write_text(
        "[geometry]\naperture_m = 1.5e-3\nsection_length_m = 4e-3\n[air]\n"
        + "".join(f"{k} = {json.dumps(v)}\n" for k, v in CONFIG["air"].items()))
    qt = f.probes["time_s"]
    (run / "probes.csv").write_text("time_s,q_m_s\n" + "".join(
        f"{float(a)!r},{float(b)!r}\n" for a, b in zip(qt, f.probes["q_m_s"])))
    return run, f, setup


def test_per_cycle_table_of_a_twin_against_itself(tmp_path):
    run, f, setup = _twin_as_run(tmp_path)
    cycles, rows = cycle_measures(f, static_response(setup, 2.6e-3), z_probe=2.6e-3)
    assert len(cycles) >= 2                      # one per forcing period (suction → injection)
    for c in cycles[:2]:
        assert 0.0 < c.flow_time_top_s < 0.02
        assert c.q_mean_m_s > 0 and c.deficit_peak > 0
        assert c.dp_min_pa < 0 < c.dp_max_pa                   # suction, then injection
    assert len(cycles) >= 3
    assert cycles[2].start_s - cycles[1].start_s == pytest.approx(0.02, rel=0.1)
    cmp_ = compare_twin(run, J=10.0, variants=True, cells_per_bin=1)
    assert cmp_.twin.setup.params.tube_length_m == pytest.approx(setup.params.tube_length_m)
    pairs = cmp_.pairs()
    assert len(pairs) == len(cycles)
    for d, t in pairs:
        assert t is not None
        for key in ("flow_time_top_s", "q_mean_m_s", "dp_flow_min_pa"):
            a, b = getattr(d, key), getattr(t, key)
            assert (math.isnan(a) and math.isnan(b)) or b == pytest.approx(a, rel=0.05, abs=1e-6)
    assert {a["quantity"] for a in cmp_.attribution} >= {"flow rate q̄ per cycle",
                                                        "decompaction front speed"}
    flow = next(a for a in cmp_.attribution if a["key"] == "q_mean_m_s")
    assert flow["agrees"] is True
    # the report is one self-contained page
    from validation.twin_report import write_twin_report
    page = write_twin_report(cmp_)
    text = page.read_text()
    assert page.name == "twin.html" and "data:image/png;base64," in text
    assert "regime" in text and "src=\"http" not in text


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "validation.cli", "twin", *args],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args,needle", [
    (["/nonexistent/run"], "RUN_DIR"),
    (["{tmp}"], "fields.npz"),
    (["{run}", "--J", "-3"], "--J"),
    (["{run}", "--J", "abc"], "--J"),
])
def test_cli_bad_input_is_one_line_exit_2(tmp_path, args, needle):
    run = tmp_path / "r"
    run.mkdir()
    (run / "fields.npz").write_bytes(b"")
    args = [a.format(tmp=tmp_path, run=run) for a in args]
    proc = _cli(*args)
    assert proc.returncode == 2, proc.stderr
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and needle in lines[0], proc.stderr


def test_cli_writes_the_page_and_json(tmp_path):
    run, _, _ = _twin_as_run(tmp_path, duration_s=0.045)
    proc = _cli(str(run), "--J", "10", "--json", "--no-variants")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["html"].endswith("twin.html") and (run / "twin.html").is_file()
    assert out["setup"]["params"]["outlet_forcing"] == "square"
    assert len(out["dem"]["cycles"]) >= 2 and len(out["twin"]["cycles"]) >= 2
    assert out["setup"]["cells_per_bin"] == 4
