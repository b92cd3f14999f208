"""validation/closure.py release phases: J is recovered from a slab column integrated with a
known J (validation/synthetic_slabs.py), and the phase-blind regression is not (SPEC §4.10)."""
import json
import warnings

import numpy as np
import pytest

from validation.closure import (ClosureSettings, ReleaseSettings, campaign_closure,
                                extract_closure, isotonic_closure, pooled_slab_regression,
                                slab_closure, slab_stability)
from validation.slabs import save_slabs
from validation.synthetic_slabs import SyntheticSlabParams, binned_fields, synthetic_slabs

FAST = ReleaseSettings(n_bootstrap=1000)


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def test_j_within_five_percent_and_interval_covers_it_in_18_of_20_seeds():
    hits, errors = 0, []
    for seed in range(20):
        res = slab_closure(synthetic_slabs(seed=100 + seed), FAST, keep_samples=False)
        errors.append(abs(res.j_closure / 450.0 - 1.0))
        hits += res.j_ci[0] <= 450.0 <= res.j_ci[1]
        # identified: the interval excludes zero and is ≤ 25 % of J either side
        assert res.j_ci[0] > 0 and (res.j_ci[1] - res.j_ci[0]) / 2 < 0.25 * res.j_closure
    assert max(errors) < 0.05, errors
    assert hits >= 18, hits


@pytest.mark.parametrize("J", [150.0, 1500.0])
def test_other_j_values_are_recovered(J):
    res = slab_closure(synthetic_slabs(j_closure=J, seed=7), FAST)
    assert abs(res.j_closure / J - 1.0) < 0.05
    assert res.r2 > 0.95


def test_release_phases_are_where_the_closure_holds():
    slabs = synthetic_slabs(seed=3)
    res = slab_closure(slabs, FAST)
    truth = slabs.extra["synthetic_in_closure"]
    s = res.samples
    idx = np.searchsorted(slabs.time_s, s.time_s)
    assert truth[idx, s.slab].mean() > 0.97
    # every cut of the rule is exercised by the column's regimes
    assert res.phase_end_counts.get("speed stopped growing", 0) > 5
    assert res.phase_end_counts.get("outlet took over", 0) > 5
    assert res.n_events == SyntheticSlabParams().n_cycles


def test_pooled_regression_over_all_phases_fails_on_the_same_slabs():
    slabs = synthetic_slabs(seed=4)
    good = slab_closure(slabs, FAST)
    pooled = pooled_slab_regression(slabs, FAST)
    assert good.r2 > 0.95
    biased = not (pooled.j_ci[0] <= 450.0 <= pooled.j_ci[1])
    assert biased or pooled.r2 < 0.1, (pooled.j_closure, pooled.j_ci, pooled.r2)
    assert abs(pooled.j_closure / 450.0 - 1.0) > 0.3


def test_todays_eulerian_regression_fails_on_the_binned_slabs():
    # the same motion binned into fields.npz form, through the pooled Eulerian estimator
    fields = binned_fields(synthetic_slabs(seed=4))
    res = extract_closure(fields, ClosureSettings(n_bootstrap=300))
    assert not (res.j_ci[0] <= 450.0 <= res.j_ci[1]) or res.r2 < 0.1
    assert res.r2 < 0.1 and abs(res.j_closure / 450.0 - 1.0) > 0.3


def test_several_runs_pool_consistently_and_stably():
    runs = [synthetic_slabs(seed=s) for s in (11, 12, 13)]
    res = slab_closure(runs, FAST)
    assert res.n_runs == 3 and len(res.per_run) == 3
    assert res.runs_test.dof == 2 and res.runs_test.p_value > 0.01
    assert res.events_test.p_value > 0.01
    assert res.j_ci[0] <= 450.0 <= res.j_ci[1]
    stab = slab_stability(runs, FAST, baseline=res)
    rows = {r.change: r for r in stab.rows}
    assert rows["time stride ×2"].within_interval, rows["time stride ×2"]
    for name in ("first half of the runs", "second half of the runs"):
        assert rows[name].within_interval, rows[name]
    assert stab.halves_test.p_value > 0.01
    # no dependence on drive, velocity or phase where the closure is linear by construction
    for dep in res.dependence:
        assert dep.constancy.p_value > 0.001, dep.variable
    mapping = json.loads(json.dumps(res.to_mapping(), allow_nan=False))
    assert mapping["n_runs"] == 3 and len(mapping["per_event"]) == res.n_events
    assert mapping["cycles_without_rest"] == 0
    assert json.loads(json.dumps(stab.to_mapping(), allow_nan=False))["rows"][0]["change"] \
        == "time stride ×2"


def test_a_closure_of_another_form_is_shown():
    # a = J d0 √(d/d0) g: monotone but not linear in the deficit
    res = slab_closure(synthetic_slabs(seed=5, deficit_power=0.5), FAST)
    dep = {d.variable: d for d in res.dependence}["deficit"]
    assert dep.constancy.p_value < 1e-3
    assert dep.slope_per_unit < 0            # J falls with the deficit, as √d/d does
    assert res.r2_cv_isotonic > res.r2_cv_linear + 0.1
    assert res.r2_isotonic > res.r2


def test_isotonic_closure_recovers_a_monotone_phi():
    rng = np.random.default_rng(0)
    d = rng.uniform(0, 0.01, 500)
    g = rng.uniform(5, 20, 500)
    a = 300.0 * np.sqrt(d * 0.01) * g
    ds, phi, r2 = isotonic_closure(d, g, a)
    assert np.all(np.diff(phi) >= 0)
    assert r2 > 0.99
    assert np.allclose(np.interp(0.005, ds, phi), 300 * np.sqrt(0.005 * 0.01), rtol=0.05)


def test_campaign_pools_each_point(tmp_path):
    points = []
    for j, seeds in ((450.0, (21, 22)), (150.0, (23,))):
        dirs = []
        for seed in seeds:
            run = tmp_path / f"j{int(j)}_{seed}"
            save_slabs(run, synthetic_slabs(j_closure=j, seed=seed))
            dirs.append(run)
        points.append(({"j_true": j}, dirs))
    points.append(({"j_true": 0.0}, [tmp_path / "missing"]))
    camp = campaign_closure(points, FAST)
    table = camp.table("j_true")
    assert [row[0] for row in table] == [450.0, 150.0]
    for value, J, lo, hi in table:
        assert abs(J / value - 1) < 0.05
    assert camp.points[0].result.n_runs == 2
    assert camp.points[2].result is None and "slabs.npz" in camp.points[2].error
    assert camp.to_mapping()["points"][1]["parameters"] == {"j_true": 150.0}


def test_few_clusters_get_the_t_interval():
    # three runs of one release each: the studentized bootstrap over 3 clusters is unbounded
    # (a resample repeating one cluster has SE 0); the interval is Student's t on 2 dof
    from scipy import stats
    from validation.closure import _bootstrap, _ratio_se
    num, den = np.array([241.9, 332.2, 217.2]), np.array([2.09, 3.27, 3.61])
    j, se, n = _ratio_se(num, den)
    (lo, hi), pct = _bootstrap(num, den, FAST)
    q = stats.t.ppf(0.975, 2)
    assert (lo, hi) == pytest.approx((j - q * se, j + q * se), rel=1e-12)
    ratios = num / den             # a resample of one cluster three times: its own ratio
    assert ratios.min() - 1e-9 <= pct[0] < pct[1] <= ratios.max() + 1e-9
