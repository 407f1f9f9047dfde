"""feasible() in sensed and changing scenes: a fused point cloud of a scene's solids, with
and without flying pixels, and objects that move, against labels of the true solids.

    python benchmarks/scene_clouds.py [--run runs/default] [--scene conf/scene/workbench.yaml]
        [--poses 1000] [--spacing 0.005] [--noise 0.0015] [--drop 0.02] [--resolution 0.01 0.005]
        [--flying 300] [--moves 300] [--seed 0] [--out FILE]

The cloud is what a depth camera fused from all sides would give: every solid's surface
sampled at ``--spacing`` m, each point moved by Gaussian noise of ``--noise`` m per axis,
``--drop`` of them lost. The labels come from the true solids (GeoFIK swept over q7 in
0.5 deg steps, every branch, with solve()'s checks: benchmarks/scene.py's oracle). Printed,
in one run:

- readiness: points to a checked first query (Scene.points, the octree, the pools), for this
  cloud and for one of 250,000 points;
- ``feasible(x, scene=cloud)`` against the true labels: TPR, TNR, and the share of
  ``solve(x, k=1, scene=cloud)``'s ok answers that touch a true solid (an exact checker);
- the same with ``--flying`` flying pixels in the air over the table, filtered by
  ``min_points=3`` (and unfiltered, for reference);
- one pose: median and p99, in the cloud and in the hand-typed scene;
- a moved object: ``scene.move()`` then one query, against a query in the unchanged scene
  (the same poses, alternated), and the memory over ``--moves`` distinct scenes;
- the cloud through YAML (a .npy file) against Scene.points: the same digest and answers.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.scene import oracle, sample_poses  # noqa: E402


def surface(obj, spacing: float, rng: np.random.Generator) -> np.ndarray:
    """Points (M,3) on a box's, cylinder's or sphere's surface about every ``spacing`` m, in
    the scene's frame."""
    if obj.shape == "box":
        h = np.asarray(obj.size) / 2
        faces = []
        for ax in range(3):
            u, v = [a for a in range(3) if a != ax]
            gu = np.arange(-h[u], h[u] + 1e-9, spacing)
            gv = np.arange(-h[v], h[v] + 1e-9, spacing)
            U, V = (a.ravel() for a in np.meshgrid(gu, gv))
            for s in (-1, 1):
                f = np.zeros((len(U), 3))
                f[:, u], f[:, v], f[:, ax] = U, V, s * h[ax]
                faces.append(f)
        local = np.concatenate(faces)
    elif obj.shape == "cylinder":
        r, L = obj.size
        th = np.arange(0, 2 * np.pi, spacing / r)
        z = np.arange(-L / 2, L / 2 + 1e-9, spacing)
        T, Z = (a.ravel() for a in np.meshgrid(th, z))
        side = np.stack([r * np.cos(T), r * np.sin(T), Z], 1)
        g = np.arange(-r, r + 1e-9, spacing)
        X, Y = (a.ravel() for a in np.meshgrid(g, g))
        disc = np.stack([X, Y], 1)[r * r >= X**2 + Y**2]
        caps = [np.c_[disc, np.full(len(disc), s * L / 2)] for s in (-1, 1)]
        local = np.concatenate([side, *caps])
    elif obj.shape == "sphere":
        r = obj.size[0]
        n = int(4 * np.pi * r * r / spacing**2) + 1
        i = np.arange(n) + 0.5
        phi, th = np.arccos(1 - 2 * i / n), np.pi * (1 + 5**0.5) * i
        local = r * np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)
    else:
        raise SystemExit(f"{obj.name}: sample boxes, cylinders and spheres only")
    return local @ obj.pose[:3, :3].T + obj.pose[:3, 3]


def fused_cloud(scene, spacing, noise, drop, rng) -> np.ndarray:
    pts = np.concatenate([surface(o, spacing, rng) for o in scene.objects])
    pts = pts + rng.normal(0, noise, pts.shape)
    return pts[rng.random(len(pts)) >= drop]


def flying_pixels(n: int, rng) -> np.ndarray:
    """n points in the air over the table (its top is z = 0; x 0.3-1.0, y -0.6-0.6 m)."""
    return rng.uniform([0.3, -0.6, 0.05], [1.0, 0.6, 0.6], (n, 3))


def ready_ms(m, pts, resolution, min_points, x1) -> float:
    """ms from points (N,3) to one answered query: Scene.points, the checker, the query."""
    from pipeline.scene import Scene

    t = time.perf_counter()
    s = Scene([Scene.points("cloud", pts, resolution, min_points=min_points)])
    m.feasible(x1, scene=s)
    return (time.perf_counter() - t) * 1e3


def quantiles(seconds: np.ndarray) -> dict:
    return {
        "median_ms": float(np.median(seconds) * 1e3),
        "p90_ms": float(np.percentile(seconds, 90) * 1e3),
        "p99_ms": float(np.percentile(seconds, 99) * 1e3),
    }


def decided(m, robot, ik, truth_scene, cloud_scene, x, truth) -> dict:
    """feasible(x, scene=cloud) against the true labels, and the ok answers that touch a
    true solid (an exact checker of the true scene)."""
    from pipeline.stages.evaluate.scene import rates, unverified

    sol = m.solve(x, k=1, scene=cloud_scene)
    ok = sol.ok[:, 0]
    bad = unverified(robot, truth_scene, ik, sol.q[ok, 0], x[ok])
    return {
        **rates(ok, truth),
        "ok": int(ok.sum()),
        "ok_touching_a_solid": bad,
        "ok_touching_share": bad / max(1, int(ok.sum())),
    }


def moving(m, scene, x, n: int, rng) -> dict:
    """A moved object then one query, against one query in the unchanged scene, alternated
    over the same poses; the memory kept over n distinct scenes."""
    from pipeline.stages.evaluate.scene import one_at_a_time

    name = scene.objects[-1].name
    p0 = scene.objects[-1].pose[:3, 3]
    m.feasible(x[:1], scene=scene)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    moved, still = np.empty(n), np.empty(n)
    for i in range(n):
        xi = x[i % len(x) : i % len(x) + 1]
        still[i] = one_at_a_time(lambda p: m.feasible(p, scene=scene), xi)[0]
        t = time.perf_counter()
        s = scene.move(name, p0 + rng.uniform(-0.1, 0.1, 3))
        m.feasible(xi, scene=s)
        moved[i] = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "object": name,
        "moved_then_query": quantiles(moved),
        "unchanged_query": quantiles(still),
        "ratio_of_medians": float(np.median(moved) / np.median(still)),
        "rss_growth_mib": rss - rss0,
        "scenes": n,
    }


def through_yaml(m, pts, resolution, x) -> dict:
    from pipeline.scene import Scene

    d = Path(tempfile.mkdtemp())
    np.save(d / "cloud.npy", pts)
    (d / "cloud.yaml").write_text(
        f"objects:\n  - name: cloud\n    points: {{path: cloud.npy, resolution: {resolution}}}\n"
    )
    a, b = Scene.load(d / "cloud.yaml"), Scene([Scene.points("cloud", pts, resolution)])
    return {
        "same_digest": a.digest() == b.digest(),
        "same_answers": bool(np.array_equal(m.feasible(x, scene=a), m.feasible(x, scene=b))),
    }


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--run", default="runs/default")
    ap.add_argument("--scene", default=str(ROOT / "conf" / "scene" / "workbench.yaml"))
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument("--spacing", type=float, default=0.005)
    ap.add_argument("--noise", type=float, default=0.0015)
    ap.add_argument("--drop", type=float, default=0.02)
    ap.add_argument("--resolution", type=float, nargs="+", default=[0.01, 0.005])
    ap.add_argument("--flying", type=int, default=300)
    ap.add_argument("--moves", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()

    from pipeline.config import IKConfig
    from pipeline.models.api import ReachabilityModel
    from pipeline.scene import Scene
    from pipeline.solve import Verifier
    from pipeline.stages.evaluate.scene import one_at_a_time

    rng = np.random.default_rng(a.seed)
    m = ReachabilityModel.load(a.run, device="cpu")
    robot, truth_scene, ik = m.robot, Scene.load(a.scene), IKConfig(**m.config["ik"])
    x = sample_poses(robot, rng, a.poses)
    t0 = time.perf_counter()
    truth, *_ = oracle(robot, Verifier(robot).with_scene(truth_scene), ik, 0.5, x)
    print(
        f"labels: {len(x)} poses, {truth.mean():.3f} feasible in the true scene, {time.perf_counter() - t0:.0f} s",
        flush=True,
    )

    pts = fused_cloud(truth_scene, a.spacing, a.noise, a.drop, rng)
    big = np.concatenate([pts] * (250_000 // len(pts) + 1))[:250_000] + rng.normal(
        0, a.noise, (250_000, 3)
    )
    ready_ms(m, pts[:100], 0.01, 1, x[:1])  # the first octree's import and warm-up
    res: dict = {"poses": len(x), "feasible_true": float(truth.mean()), "cloud_points": len(pts)}
    noisy = np.vstack([pts, flying_pixels(a.flying, rng)])
    for r in a.resolution:
        cloud = Scene([Scene.points("cloud", pts, r)])
        res[f"resolution {r}"] = {
            "ready_ms": {
                "this_cloud": ready_ms(m, pts, r, 1, x[:1]),
                "250k_points": ready_ms(m, big, r, 1, x[:1]),
            },
            "cloud": decided(m, robot, ik, truth_scene, cloud, x, truth),
            "flying_filtered": decided(
                m,
                robot,
                ik,
                truth_scene,
                Scene([Scene.points("cloud", noisy, r, min_points=3)]),
                x,
                truth,
            ),
            "flying_unfiltered": decided(
                m, robot, ik, truth_scene, Scene([Scene.points("cloud", noisy, r)]), x, truth
            ),
            "one_pose_cloud": quantiles(
                one_at_a_time(lambda p, c=cloud: m.feasible(p, scene=c), x)
            ),
        }
        print(json.dumps({f"resolution {r}": res[f"resolution {r}"]}, indent=1), flush=True)
    cloud = Scene([Scene.points("cloud", pts, a.resolution[0])])
    res["one_pose_typed"] = quantiles(one_at_a_time(lambda p: m.feasible(p, scene=truth_scene), x))
    res["moving_typed"] = moving(m, truth_scene, x, a.moves, rng)
    res["moving_in_cloud"] = moving(
        m, cloud.add(truth_scene.objects[-1]), x, min(a.moves, 100), rng
    )
    res["yaml_vs_code"] = through_yaml(m, pts, a.resolution[0], x[:200])
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
