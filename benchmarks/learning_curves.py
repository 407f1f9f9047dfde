"""Learning curves of the two models behind the product: the held-out metric against
training seconds, to size ``train.feasibility.steps``, ``sets.labels.n`` and
``train.flow.steps`` by measurement.

    python benchmarks/learning_curves.py [--run runs/default] [--flow-steps 1500 3000 6000 12000]
        [--feas-steps 1000 2000 4000] [--label-n 45000 90000] [--poses 1000]
        [--out benchmarks/results/learning_curves.json] [overrides...]

Each point is a separate training run with its own cosine schedule (a snapshot midway
through a long run is not what a shorter run gives), written as a part file beside copies of
``--run``'s other models, loaded by ``ReachabilityModel.load`` and asked what the product
is asked:

- the classifier: ``feasible()`` TPR and TNR on the near-arm set (``paths.validation_near``)
  and TNR on the box set (``paths.validation``), all labelled by 200-restart IK; a run per
  ``--feas-steps`` on all the labels and on the first n labelled poses of each ``--label-n``
  (what ``sets.labels.n=n`` labels, since every chunk's randomness derives from its index).
  Besides the calibrated threshold's TPR/TNR, the ROC point (TNR at 99.5% and 99% recall),
  which is free of the calibration's noise.
- the flow: ``solve(k=1)`` batched on ``--poses`` near-arm poses labelled feasible: the share
  found (every ``ok`` is verified by solve itself), and its cost per pose, at solve's default
  rounds and at each of ``--rounds``. Overrides (``train.flow.lr=2e-3``) set the flow's
  other settings.

``--merge`` adds the points of earlier outputs (the reference is measured again).

``--run``'s own models are scored too, as the reference point at their trained size. Prints a
table and writes the JSON and a figure (``.png`` beside it).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def score_classifier(run: Path, sets: dict) -> dict:
    from pipeline import ReachabilityModel

    m = ReachabilityModel.load(run, device="cpu")
    out = {}
    for name, (x, y) in sets.items():
        yes = m.feasible(x)
        out[f"{name}_tpr"] = float(yes[y == 1].mean())
        out[f"{name}_tnr"] = float((~yes[y == 0]).mean())
        # the ROC at fixed recall: free of the threshold's calibration noise
        score = m.feasibility_score(x)
        for tpr in (0.99, 0.995):
            cut = np.quantile(score[y == 1], 1 - tpr)
            out[f"{name}_tnr_at_tpr{tpr:g}"] = float((score[y == 0] < cut).mean())
    return out


def score_flow(run: Path, x: np.ndarray, rounds: list[int]) -> dict:
    """solve(k=1) batched on feasible poses x: the share found and the cost per pose, at
    solve's default rounds (``solve_found``) and at each of ``rounds`` more."""
    from pipeline import ReachabilityModel

    m = ReachabilityModel.load(run, device="cpu")
    m.solve(x[:8], k=1)  # warm
    out = {}
    for r in [None, *rounds]:
        t = time.perf_counter()
        res = m.solve(x, k=1, rounds=r)
        dt = time.perf_counter() - t
        tag = "" if r is None else f"_rounds{r}"
        out |= {
            f"solve_found{tag}": float(res.ok[:, 0].mean()),
            f"solve_ms_per_pose{tag}": 1e3 * dt / len(x),
        }
    return out


def scratch_run(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("model.pt", "feasibility.pt", "flow.pt"):
        shutil.copy2(src / name, dst / name)
    return dst


def classifier_points(a, cfg, robot, sets, tmp: Path) -> list[dict]:
    from dataclasses import replace

    from pipeline.data.validation import read_labelled
    from pipeline.models import feasibility as F
    from pipeline.models.checkpoint import save_part
    from pipeline.regions import beyond_reach

    v = read_labelled(Path(cfg.paths.labels), robot.nq, robot=cfg.robot.name)
    geo = F.ArmGeometry.from_chain(robot.chain)
    sizes = [len(v["x"]), *(n for n in a.label_n if n < len(v["x"]))]
    runs = [(n, s) for n in sizes for s in a.feas_steps]
    points = []
    for n, steps in runs:
        x, y = v["x"][:n], v["label"][:n]
        keep = ~beyond_reach(x, robot.chain)
        spec = replace(cfg.train.feasibility, steps=steps)
        t = time.perf_counter()
        net, rep = F.fit(x[keep], y[keep], geo, spec, seed=cfg.train.seed)
        seconds = time.perf_counter() - t
        run = scratch_run(Path(a.run), tmp / f"feas_{n}_{steps}")
        save_part(
            run / "feasibility.pt",
            "feasibility",
            F.to_blob(net, rep),
            cfg.robot.name,
            robot.joint_names,
        )
        p = {
            "model": "classifier",
            "labels": n,
            "steps": steps,
            "batch": spec.batch,
            "lr": spec.lr,
            "train_s": seconds,
        }
        p |= score_classifier(run, sets)
        print(json.dumps(p), flush=True)
        points.append(p)
    return points


def flow_points(a, overrides, x_feasible: np.ndarray, tmp: Path) -> list[dict]:
    from pipeline.compose import compose
    from pipeline.data import shards as sh
    from pipeline.kinematics.robot import load_robot
    from pipeline.models.checkpoint import save_part
    from pipeline.stages.train_flow import train_flow
    from pipeline.training_data import open_data

    points = []
    for steps in a.flow_steps:
        cfg = compose([*overrides, f"train.flow.steps={steps}"])
        robot = load_robot(cfg.robot)
        manifest = open_data(cfg)
        x_norm = sh.read_split(manifest, "train", limit=cfg.train.eval_samples)[1]
        t = time.perf_counter()
        blob = train_flow(cfg, robot, manifest, x_norm, "cpu")
        seconds = time.perf_counter() - t
        run = scratch_run(Path(a.run), tmp / f"flow_{steps}_lr{cfg.train.flow.lr:g}")
        save_part(run / "flow.pt", "flow", blob, cfg.robot.name, robot.joint_names)
        p = {"model": "flow", "steps": steps, "train_s": seconds, "lr": cfg.train.flow.lr}
        p |= score_flow(run, x_feasible, a.rounds)
        print(json.dumps(p), flush=True)
        points.append(p)
    return points


def reference(a, cfg, sets, x_feasible) -> list[dict]:
    """--run's own models at their trained sizes (training seconds from their reports)."""
    import torch

    run = Path(a.run)
    fe = torch.load(run / "feasibility.pt", weights_only=True)["blob"]
    fl = torch.load(run / "flow.pt", weights_only=True)["blob"]
    rep_f, rep_q = fe.get("report", {}), fl.get("report", {})
    out = [
        {
            "model": "classifier",
            "reference": True,
            "labels": int(rep_f.get("train_n", 0)),
            "steps": int(rep_f.get("steps", 0)),
            "train_s": float(rep_f.get("seconds", np.nan)),
        }
        | score_classifier(run, sets),
        {
            "model": "flow",
            "reference": True,
            "steps": int(rep_q.get("steps", 0)),
            "train_s": float(rep_q.get("seconds", np.nan)),
        }
        | score_flow(run, x_feasible, a.rounds),
    ]
    for p in out:
        print(json.dumps(p), flush=True)
    return out


def _goal_axes(ax, xlabel: str, ylabel: str, title: str) -> None:
    """Labels, a legend and the 0.99 goal as a dotted line."""
    ax.axhline(0.99, color="grey", ls=":", lw=1)
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.legend(fontsize=7)


def figure(points: list[dict], path: Path) -> None:
    """Left: the classifier's ROC point (near-arm TNR at 99.5% and 99% recall) against
    training seconds, a line per label count; right: solve(k=1)'s share found against the
    flow's training seconds, a line per rounds setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    cls = [p for p in points if p["model"] == "classifier"]
    for p in cls:
        p.setdefault("batch", 1024)
    for n, batch in sorted({(p["labels"], p["batch"]) for p in cls if not p.get("reference")}):
        for key, style in (("near_tnr_at_tpr0.995", "o-"), ("near_tnr_at_tpr0.99", "s:")):
            pts = sorted(
                (
                    p
                    for p in cls
                    if (p["labels"], p["batch"]) == (n, batch)
                    and key in p
                    and not p.get("reference")
                ),
                key=lambda p: p["train_s"],
            )
            if pts:
                ax1.plot(
                    [p["train_s"] for p in pts],
                    [p[key] for p in pts],
                    style,
                    label=f"{n // 1000}k labels, batch {batch}: TNR at TPR {key.split('tpr')[-1]}",
                )
    _goal_axes(
        ax1,
        "classifier training seconds (2-core CPU)",
        "near-arm TNR",
        "feasibility classifier (5,000 near-arm poses, 200-restart IK)",
    )
    flows = [p for p in points if p["model"] == "flow"]
    for p in flows:
        p.setdefault("lr", 1e-3)
    for lr in sorted({p["lr"] for p in flows}):
        keys = sorted({k for p in flows if p["lr"] == lr for k in p if k.startswith("solve_found")})
        for key in keys:
            pts = sorted(
                (p for p in flows if p["lr"] == lr and key in p), key=lambda p: p["train_s"]
            )
            rounds = "3 (default)" if key == "solve_found" else key.rsplit("rounds", 1)[-1]
            ax2.plot(
                [p["train_s"] for p in pts],
                [p[key] for p in pts],
                "o-" if key == "solve_found" else "x:",
                label=f"lr {lr:g}, {rounds} rounds",
            )
    for p in flows:
        ax2.annotate(f"{p['steps']}", (p["train_s"], p["solve_found"]), fontsize=7)
    _goal_axes(
        ax2,
        "flow training seconds (2-core CPU; labels: steps)",
        "share of feasible poses found",
        "flow p(q|x): solve(k=1) on near-arm poses",
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", default="runs/default")
    ap.add_argument("--flow-steps", type=int, nargs="*", default=[1500, 3000, 6000, 12000])
    ap.add_argument("--feas-steps", type=int, nargs="*", default=[1000, 2000, 4000])
    ap.add_argument("--label-n", type=int, nargs="*", default=[45000, 90000])
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument(
        "--rounds", type=int, nargs="*", default=[], help="also score solve at these rounds"
    )
    ap.add_argument("--keep", help="keep the trained runs under this directory")
    ap.add_argument(
        "--merge", nargs="*", default=[], help="earlier output JSON whose points join these"
    )
    ap.add_argument("--out", default="benchmarks/results/learning_curves.json")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args()

    import torch

    from pipeline.compose import compose
    from pipeline.data.validation import read_labelled
    from pipeline.kinematics.robot import load_robot

    torch.set_num_threads(2)
    cfg = compose(a.overrides)
    robot = load_robot(cfg.robot)
    near = read_labelled(Path(cfg.paths.validation_near), robot.nq, robot=cfg.robot.name)
    box = read_labelled(Path(cfg.paths.validation), robot.nq, robot=cfg.robot.name)
    sets = {"near": (near["x"], near["label"]), "box": (box["x"], box["label"])}
    x_feasible = near["x"][near["label"] == 1][: a.poses]
    points = reference(a, cfg, sets, x_feasible)
    with tempfile.TemporaryDirectory() as tmp:
        where = Path(a.keep) if a.keep else Path(tmp)
        points += classifier_points(a, cfg, robot, sets, where)
        points += flow_points(a, a.overrides, x_feasible, where)
    for path in a.merge:
        points += [
            p for p in json.loads(Path(path).read_text())["points"] if not p.get("reference")
        ]
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"poses": len(x_feasible), "points": points}, indent=1))
    figure(points, out.with_suffix(".png"))
    print(f"{'model':<11} {'labels':>7} {'steps':>6} {'train s':>8}  metrics")
    for p in points:
        rest = {
            k: round(v, 4)
            for k, v in p.items()
            if k not in ("model", "labels", "steps", "train_s", "reference")
        }
        ref = " (trained model)" if p.get("reference") else ""
        print(
            f"{p['model']:<11} {p.get('labels', ''):>7} {p['steps']:>6} {p['train_s']:>8.0f}  {rest}{ref}"
        )
    print(f"wrote {out} and {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
