"""The engine wrapper on real LIGGGHTS: views, property/atom vectors, and how failures arrive."""
import numpy as np
import pytest

from dem.worker import EngineError, call_in_worker, run_commands

pytestmark = pytest.mark.engine

BOX = ["atom_style granular", "atom_modify map array", "boundary f f f", "newton off",
       "communicate single vel yes", "units si",
       "region box block -0.01 0.01 -0.01 0.01 -0.01 0.01 units box", "create_box 1 box",
       "neighbor 0.0005 bin", "neigh_modify delay 0",
       "fix m1 all property/global youngsModulus peratomtype 1e7",
       "fix m2 all property/global poissonsRatio peratomtype 0.25",
       "fix m3 all property/global coefficientRestitution peratomtypepair 1 0.9",
       "fix m4 all property/global coefficientFriction peratomtypepair 1 0.4",
       "pair_style gran model hertz tangential history", "pair_coeff * *", "timestep 1e-5",
       "create_atoms 1 single 0.0 0.0 0.0 units box", "create_atoms 1 single 0.005 0.0 0.0 units box",
       "set atom * diameter 0.001 density 2500",
       "fix integr all nve/sphere"]


def engine_views(log_path):
    """Runs in the worker: views are live, writable, re-fetched after runs."""
    from dem.engine import Engine
    with Engine(log_path) as e:
        e.commands(BOX)
        e.command("fix pa all property/atom pushx scalar no no no 0.0")
        e.command("variable fx atom f_pa")
        e.command("fix push all addforce v_fx 0.0 0.0")
        e.run(0)
        ids = np.array(e.ids())
        push = e.extract_fix_peratom("pa")
        push[ids == 2] = 1e-6                     # 1 µN on atom 2 only
        v = e.velocities()
        v[ids == 1, 2] = 0.1                      # kick atom 1 up through the view
        e.run(100, pre=False)
        x = np.array(e.positions()); v = np.array(e.velocities()); ids = np.array(e.ids())
        mass = np.array(e.masses())
        return {"natoms": e.natoms, "x": x[np.argsort(ids)], "v": v[np.argsort(ids)],
                "m": mass[np.argsort(ids)], "time_s": e.time_s, "step": e.step,
                "radius": np.array(e.radii())}


def test_views_and_property_atom(tmp_path):
    out = call_in_worker(engine_views,
                         str(tmp_path / "log.liggghts"), log_files=[tmp_path / "log.liggghts"])
    assert out["natoms"] == 2 and out["step"] == 100
    assert out["time_s"] == pytest.approx(1e-3)
    assert np.allclose(out["radius"], 0.5e-3)
    m = out["m"][0]
    assert m == pytest.approx(2500 * np.pi / 6 * 1e-9)
    # atom 1: the velocity written through the view persists (no gravity, no contacts)
    assert out["v"][0, 2] == pytest.approx(0.1)
    assert out["x"][0, 2] == pytest.approx(0.1 * 1e-3, rel=1e-6)
    # atom 2: the property/atom value drove fix addforce from the next force evaluation on:
    # velocity Verlet's first half-kick still used the setup force (0), so v = F (n − ½) dt / m
    assert out["v"][1, 0] == pytest.approx(1e-6 * 99.5e-5 / m, rel=1e-9)
    assert out["v"][0, 0] == 0.0


def test_input_error_arrives_as_exception(tmp_path):
    with pytest.raises(EngineError) as info:
        run_commands(BOX + ["fix bad all wall/gran model hertz tangential history primitive type 1 qplane 0.0"],
                     tmp_path)
    err = info.value
    assert err.exitcode == 1                      # LIGGGHTS called exit(1)
    assert err.error_line.startswith("ERROR")
    assert "ERROR" in err.log_tail and "create_box" in err.log_tail


def test_lost_atom_arrives_as_exception(tmp_path):
    # an atom shot out of a fixed-boundary box: `thermo_modify lost error` → Error::all → exit(1)
    cmds = BOX + ["velocity all set 100.0 0.0 0.0", "thermo 10", "thermo_modify lost error", "run 100"]
    with pytest.raises(EngineError) as info:
        run_commands(cmds, tmp_path)
    assert "Lost atoms" in info.value.error_line


def test_worker_survives_and_returns(tmp_path):
    out = run_commands(BOX + ["run 10"], tmp_path)
    assert out == {"natoms": 2, "step": 10}


def test_crash_of_worker_arrives_as_exception(tmp_path):
    # any hard crash (here a NULL read, as a LIGGGHTS segfault would be) → EngineError, signal 11
    with pytest.raises(EngineError) as info:
        call_in_worker("ctypes:string_at", 0, log_files=[tmp_path / "none.log"])
    assert info.value.exitcode == -11


def test_python_error_in_worker_carries_traceback(tmp_path):
    with pytest.raises(EngineError) as info:
        call_in_worker("dem.hooks:load_object", "no_such_module_xyz:thing")
    assert "ModuleNotFoundError" in str(info.value)


def cohesion_switch_forces(log_path):
    """Runs in the worker: two overlapping beads, sjkr present at k = 0, then k switched on."""
    from dem.engine import Engine
    cmds = [c.replace("tangential history", "tangential history cohesion sjkr") for c in BOX]
    cmds.insert(cmds.index("pair_style gran model hertz tangential history cohesion sjkr"),
                "fix m6 all property/global cohesionEnergyDensity peratomtypepair 1 0.0")
    cmds = [c.replace("single 0.005 0.0 0.0", "single 0.000999 0.0 0.0") for c in cmds]
    with Engine(log_path) as e:
        e.commands(cmds)
        e.run(0)
        f_dry = float(np.array(e.forces())[np.argsort(np.array(e.ids()))][0, 0])
        # what dem.deck's cohesion_on does after settling: redefine the property, run with pre yes
        e.command("fix m6 all property/global cohesionEnergyDensity peratomtypepair 1 1e6")
        e.run(0, pre=True)
        f_wet = float(np.array(e.forces())[np.argsort(np.array(e.ids()))][0, 0])
    return f_dry, f_wet


def test_cohesion_switched_on_after_settling_takes_effect(tmp_path):
    """Regression (fill/settle at k = 0, sjkr on before opening): the redefined
    cohesionEnergyDensity acts from the next `run … pre yes`. Beads of d = 1 mm, overlap 1 µm:
    Hertz F = (4/3) E* √R* δ^{3/2}, sjkr F = k π a² with a the geometric intersection radius."""
    f_dry, f_wet = call_in_worker(cohesion_switch_forces, str(tmp_path / "log.liggghts"),
                                  log_files=[tmp_path / "log.liggghts"])
    e_star, r_star, delta, dist, r = 1e7 / (2 * (1 - 0.25 ** 2)), 0.25e-3, 1e-6, 0.999e-3, 0.5e-3
    hertz = 4 / 3 * e_star * np.sqrt(r_star) * delta ** 1.5
    area = np.pi / 4 * (-(dist - 2 * r) * dist * dist * (dist + 2 * r)) / dist ** 2
    assert f_dry == pytest.approx(-hertz, rel=1e-6)             # bead 1 pushed away (−x)
    assert f_wet == pytest.approx(-hertz + 1e6 * area, rel=1e-6)  # now pulled towards bead 2


def linear_force_fall(log_path, drag_n_s_m, force_up_n, fold_gravity):
    """Runs in the worker: two free beads under the compiled linear force (dem/callback.py),
    bead 1 with the fields a, b set, bead 2 with zero fields; gravity from fix gravity or
    folded into the force."""
    from dem.engine import Engine
    with Engine(log_path) as e:
        e.commands(BOX)
        if not fold_gravity:
            e.command("fix grav all gravity 9.81 vector 0.0 0.0 -1.0")
        e.command("fix fa all property/atom fa scalar no no no 0.")
        e.command("fix fb all property/atom fb scalar no no no 0.")
        e.command("fix lin all external pf/callback 1 1000000000")
        e.bind_linear_force("lin", "fa", "fb", gravity_z_m_s2=-9.81 if fold_gravity else None)
        e.run(0)
        ids = np.array(e.ids())
        e.extract_fix_peratom("fa")[ids == 1] = force_up_n
        e.extract_fix_peratom("fb")[ids == 1] = drag_n_s_m
        e.run(0, pre=True)          # a setup: its force includes the fields
        m = float(np.array(e.masses())[0])
        vz = []
        for _ in range(20):
            e.run(100, pre=False)
            v = np.array(e.velocities()); ids = np.array(e.ids())
            vz.append(v[np.argsort(ids), 2].copy())
        e.enable_linear_force("lin", False)
        e.run(100, pre=False)
        v_off = np.array(e.velocities())[np.argsort(np.array(e.ids())), 2]
        return {"vz": np.array(vz), "m": m, "dt": e.dt_s, "v_off": v_off}


@pytest.mark.parametrize("fold_gravity", [True, False])
def test_compiled_linear_force_reaches_the_terminal_velocity(tmp_path, fold_gravity):
    """F = a e_z − b v (+ m g): a bead released at rest follows velocity Verlet's own
    recurrence for this force to round-off (the drag acts on the half-kicked velocity of
    post_force), which approaches the analytic v_t (1 − e^(−t/τ)), v_t = (a − m g)/b,
    τ = m/b, to O(dt/τ); a bead with zero fields falls freely; switched off, only gravity
    acts."""
    m = 2500 * np.pi / 6 * 1e-9
    tau_steps = 200.0
    b = m / (tau_steps * 1e-5)
    a = 0.25 * m * 9.81              # a quarter of the weight held by the 'air'
    out = call_in_worker(linear_force_fall, str(tmp_path / "log.liggghts"), b, a, fold_gravity,
                         log_files=[tmp_path / "log.liggghts"])
    assert out["m"] == pytest.approx(m)
    dt, g = out["dt"], 9.81
    # the scheme: setup force at v = 0, then per step half-kick, force, half-kick
    v, f, expected = 0.0, a - m * g, []
    for step in range(1, 2001):
        v += 0.5 * dt * f / m
        f = (0.0 - v) * b + a - m * g
        v += 0.5 * dt * f / m
        if step % 100 == 0:
            expected.append(v)
    np.testing.assert_allclose(out["vz"][:, 0], expected, rtol=1e-12)
    t = np.arange(1, 21) * 100 * dt
    v_t = (a - m * g) / b
    np.testing.assert_allclose(out["vz"][:, 0], v_t * (1.0 - np.exp(-t / tau_steps / dt)),
                               rtol=0, atol=2e-3 * abs(v_t))
    np.testing.assert_allclose(out["vz"][:, 1], -g * t, rtol=1e-12)    # free fall
    # off: bead 1 goes on under gravity alone (its first half-kick still the last force)
    for _ in range(100):
        v += 0.5 * dt * f / m
        f = -m * g
        v += 0.5 * dt * f / m
    assert out["v_off"][0] == pytest.approx(v, rel=1e-12)


def bind_errors(log_path):
    from dem.engine import Engine
    with Engine(log_path) as e:
        e.commands(BOX)
        e.command("fix lin all external pf/callback 1 1000000000")
        msgs = []
        for args in (("nofix", "fa", "fb"), ("lin", "fa", "fb"), ("integr", "fa", "fb")):
            try:
                e.bind_linear_force(*args)
            except RuntimeError as err:
                msgs.append(str(err))
        return msgs


def test_linear_force_binding_errors_name_the_fix(tmp_path):
    msgs = call_in_worker(bind_errors, str(tmp_path / "log.liggghts"),
                          log_files=[tmp_path / "log.liggghts"])
    assert "nofix" in msgs[0] and "no fix with that id" in msgs[0]
    assert "no fix property/atom with that id" in msgs[1]
    assert "not a fix external" in msgs[2]
