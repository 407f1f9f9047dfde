import numpy as np
import pytest

from pipeline import metrics


def test_rates_exact():
    label = np.array([1, 1, 1, 0, 0, 0, 0], bool)
    pred = np.array([1, 1, 0, 0, 0, 1, 0], bool)
    r = metrics.rates(pred, label)
    assert r["TPR"] == pytest.approx(2 / 3) and r["TNR"] == pytest.approx(3 / 4)
    assert r["balanced_accuracy"] == pytest.approx((2 / 3 + 3 / 4) / 2)


def test_roc_auc_known_cases(rng):
    label = np.r_[np.ones(50, bool), np.zeros(50, bool)]
    assert metrics.roc(np.r_[np.ones(50), np.zeros(50)] + 0.0, label)["auc"] == 1.0
    assert metrics.roc(np.r_[np.zeros(50), np.ones(50)], label)["auc"] == 0.0
    assert metrics.roc(np.zeros(100), label)["auc"] == 0.5  # all ties
    s = rng.normal(size=100) + 1.0 * label
    auc = metrics.roc(s, label)["auc"]
    pairs = np.mean([a > b for a in s[label] for b in s[~label]])
    assert auc == pytest.approx(pairs)
    c = metrics.roc(s, label, points=20)
    assert len(c["fpr"]) == 20 and c["fpr"][-1] == 1.0 and c["tpr"][-1] == 1.0


def test_best_sphere_separates():
    d = np.r_[np.linspace(0.1, 0.9, 50), np.linspace(1.0, 2.0, 50)]
    label = d < 0.95
    r = metrics.best_sphere(d, label)
    assert 0.9 <= r < 1.0 and metrics.rates(d <= r, label)["balanced_accuracy"] == 1.0


def test_error_stats_and_diversity():
    s = metrics.error_stats(np.array([1.0, 2.0, 3.0, 100.0]), scale=10)
    assert s["median"] == 25.0 and s["max"] == 1000.0 and s["mean"] == 265.0
    q = np.zeros((2, 3, 4))
    q[:, 1, 0] = 1.0
    d = metrics.diversity(q)
    assert d["mean_pairwise_rad"] == pytest.approx(2 / 3)
    assert metrics.diversity(np.zeros((3, 5, 7)))["mean_pairwise_rad"] == 0.0


def test_rotation_angle():
    from pipeline.kinematics.pose import quat_to_matrix

    a = quat_to_matrix(np.array([[0, 0, 0, 1.0], [0, 0, np.sin(0.3), np.cos(0.3)]]))
    assert np.allclose(metrics.rotation_angle(a[:1].repeat(2, 0), a), [0, 0.6])


def test_distinct_solutions_and_coverage():
    from pipeline.metrics import coverage, distinct_solutions

    a, b = np.zeros(7), np.full(7, 1.0)
    q = np.stack([a, a + 0.05, b, b - 0.02, a + 0.5])
    reps = distinct_solutions(q, 0.3)
    assert len(reps) == 3 and np.allclose(reps[0], a) and np.allclose(reps[1], b)
    assert coverage(reps, np.stack([a + 0.1, b + 0.01]), 0.3) == (2, 3)
    assert coverage(reps, np.zeros((0, 7)), 0.3) == (0, 3)
    assert distinct_solutions(np.zeros((0, 7)), 0.3).shape == (0, 7)


def test_load_stats_counts_the_preempted_queries():
    """p99 of 1000 queries with 11 preempted by a 4 ms quantum is the quantum; p98 and the
    share over 1 ms say so."""
    load_stats = _harness().load_stats

    ts = np.r_[np.full(989, 0.06), np.full(11, 4.1)]
    s = load_stats(ts)
    assert s["p99_ms"] == pytest.approx(4.1) and s["p98_ms"] == pytest.approx(0.06)
    assert s["over_1ms_share"] == pytest.approx(0.011) and s["median_ms"] == pytest.approx(0.06)


def test_solve_and_geofik_alternate_in_blocks_of_the_same_poses():
    """alternating_k1_vs_geofik: solve(k=1) one pose at a time, then GeoFIK on those same
    poses, block after block, every pose asked once of each; the ratio is of the medians."""
    from types import SimpleNamespace

    from pipeline.latency import alternating_k1_vs_geofik

    calls = []
    model = SimpleNamespace(solve=lambda xb, k: calls.append(("solve", int(xb[0, 0]), k)))

    def geofik_solve(xb, k):
        calls.append(("geofik", [int(v) for v in xb[:, 0]], k))
        return SimpleNamespace(first_seconds=np.where(xb[:, 0] == 3, np.nan, 1e-4))

    x = np.arange(7.0)[:, None] * np.eye(9)[0]  # pose i carries i in its first column
    out = alternating_k1_vs_geofik(model, SimpleNamespace(solve=geofik_solve), x, block=3)
    assert calls == [
        ("solve", 0, 1),
        ("solve", 1, 1),
        ("solve", 2, 1),
        ("geofik", [0, 1, 2], 1),
        ("solve", 3, 1),
        ("solve", 4, 1),
        ("solve", 5, 1),
        ("geofik", [3, 4, 5], 1),
        ("solve", 6, 1),
        ("geofik", [6], 1),
    ]
    assert out["geofik_first_median_ms"] == pytest.approx(0.1)  # the pose it missed left out
    assert out["ratio"] == pytest.approx(out["solve_k1_median_ms"] / 0.1) and out["block"] == 3


def test_fixed_work_takes_about_what_it_is_calibrated_for():
    """The throughput control: a fixed loop calibrated to ~1 ms takes 0.3-3 ms per call
    (calibrated and timed seconds apart on a shared machine), and its length scales with
    the asked time."""
    from pipeline.latency import fixed_work, times_ms

    one, four = (float(np.median(times_ms(fixed_work(ms), 20, 2))) for ms in (1.0, 4.0))
    assert 0.3 < one < 3.0 and 2.0 < four / one < 8.0


def test_busy_loop_lasts_what_it_is_asked():
    """The machine-noise control: each call spins at least the asked time."""
    from pipeline.latency import busy_loop, times_ms

    ts = times_ms(busy_loop(0.2), 20, warmup=1)
    assert (ts >= 0.2).all()


def _harness():
    """benchmarks/harness.py, the measurement studies beside the product."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "harness.py"
    spec = importlib.util.spec_from_file_location("harness", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
