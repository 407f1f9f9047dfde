"""docs/benchmarks.md, written from the benchmarks' JSON in benchmarks/results/ (never by hand).

    python benchmarks/report.py                      # write docs/benchmarks.md
    python benchmarks/report.py --check              # exit 1 where it differs from the JSON
    python benchmarks/report.py --snapshot RUN --revision REV   # keep RUN's headline

The inputs, each written by the script that measured it:

- ``summary_<robot>.json``: a run's headline (``<run>/summary.json``, written by ``pipeline
  summary``) kept by ``--snapshot`` with the revision it was measured at;
- ``dag_timing_<robot>.json``: ``benchmarks/dag_timing.py --out`` (the DAG by stage);
- ``cold_start.json``: ``benchmarks/cold_start.py --out`` (with and without ``warmup()``);
- ``learning_curves.json``: ``benchmarks/learning_curves.py``;
- ``engines.json``: ``benchmarks/engines.py`` (its own page, docs/engines.md).

``tests/test_benchmarks.py`` checks that docs/benchmarks.md is this script's output, so its
figures cannot disagree with the JSON they came from.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS, OUT = ROOT / "benchmarks" / "results", ROOT / "docs" / "benchmarks.md"
ORDER = ("panda", "ur5", "kinova", "tiago")  # the shipped arms first, then any other

# the headline's keys (pipeline/summary.py) -> (row label, format)
HEADLINE = {
    "near_TPR": ("near-arm TPR (vs 200-restart IK)", "{:.4f}"),
    "near_TNR": ("near-arm TNR", "{:.4f}"),
    "near_TNR_classifier": ("near-arm TNR, the classifier alone", "{:.4f}"),
    "near_verified": ("near-arm poses verified by `solve()`", "{:.4f}"),
    "box_TPR": ("box TPR", "{:.4f}"),
    "box_TNR": ("box TNR", "{:.4f}"),
    "tracik_near_TPR": ("TRAC-IK near-arm TPR (1,000 poses)", "{:.4f}"),
    "tracik_near_TNR": ("TRAC-IK near-arm TNR", "{:.4f}"),
    "solve_k1_success": ("`solve(k=1)` finds (200 feasible poses)", "{:.3f}"),
    "solve_k8_success": ("`solve(k=8)` finds", "{:.3f}"),
    "solve_k1_near": ("`solve(k=1)` finds (near-arm feasible poses)", "{:.4f}"),
    "grasp_precision": ("grasp precision", "{:.3f}"),
    "grasp_recall": ("grasp recall", "{:.3f}"),
    "flow_mm": ("raw flow samples, median error (mm)", "{:.1f}"),
    "spread_rad": ("spread of 8 solutions (rad)", "{:.2f}"),
    "ik_spread_rad": ("spread of 8 multi-start IK solutions (rad)", "{:.2f}"),
    "solve_over_geofik": ("`solve(k=1)` / GeoFIK, same run", "{:.2f}x"),
    "tracik_over_feasible": ("TRAC-IK / `feasible()`, same run", "{:.0f}x"),
    "tracik_over_solve": ("TRAC-IK / `solve(k=1)`, same run", "{:.1f}x"),
    "tracik_over_solve_batched": ("TRAC-IK / batched `solve(k=1)` per pose", "{:.0f}x"),
}


def _load(name: str) -> dict | None:
    path = RESULTS / name
    return json.loads(path.read_text()) if path.is_file() else None


def _robots() -> list[str]:
    names = {p.stem.split("_", 1)[1] for p in RESULTS.glob("summary_*.json")}
    names |= {p.stem.removeprefix("dag_timing_") for p in RESULTS.glob("dag_timing_*.json")}
    return sorted(names, key=lambda r: (ORDER.index(r) if r in ORDER else len(ORDER), r))


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


def robots_section(robots: list[str]) -> list[str]:
    """Each arm's headline and DAG time, one column per arm."""
    snaps = {r: _load(f"summary_{r}.json") or {} for r in robots}
    dags = {r: _load(f"dag_timing_{r}.json") for r in robots}
    rows = []
    for key, (label, fmt) in HEADLINE.items():
        cells = [snaps[r].get("summary", {}).get(key) for r in robots]
        if any(c is not None for c in cells):
            rows.append([label, *("-" if c is None else fmt.format(c) for c in cells)])
    rows.append(["the DAG (min)", *(_minutes(dags[r]) for r in robots)])
    rows.append(["measured at", *(snaps[r].get("revision", "-") for r in robots)])
    out = ["## Robots", "", "Each arm's headline (`pipeline summary`) and its whole DAG at the"]
    out += ["default profile, on this 2-core machine alone. `-`: not in that run's headline.", ""]
    out += [*_table(["", *robots], rows), ""]
    out += [f"- **{r}**: {snaps[r]['note']}" for r in robots if snaps[r].get("note")]
    return [*out, ""]


def _minutes(dag: dict | None) -> str:
    return "-" if dag is None else f"{dag['seconds'] / 60:.1f}"


def stages_section(robots: list[str]) -> list[str]:
    """Seconds and busy cores by stage, one column per arm with a timing."""
    dags = {r: d for r in robots if (d := _load(f"dag_timing_{r}.json")) is not None}
    if not dags:
        return []
    stages = list(dict.fromkeys(s["stage"] for d in dags.values() for s in d["stages"]))
    by = {r: {s["stage"]: s for s in d["stages"]} for r, d in dags.items()}
    rows = [
        [st, *(_stage_cell(by[r].get(st)) for r in dags)]
        for st in stages  # (dict.fromkeys keeps the DAG's order)
    ]
    rows.append(
        ["**all**", *(f"**{d['seconds']:.0f} s**, {d['cores']:.2f}" for d in dags.values())]
    )
    head = ["## Time by stage", "", "Wall seconds and the cores kept busy (of 2), from"]
    head += ["`python benchmarks/dag_timing.py --out ... -- dvc repro` (or `dvc exp run -S"]
    head += ["robot=NAME`).", ""]
    return [*head, *_table(["stage", *dags], rows), ""]


def _stage_cell(s: dict | None) -> str:
    return "-" if s is None else f"{s['seconds']:.0f} s, {s['cores']:.2f}"


def cold_start_section() -> list[str]:
    d = _load("cold_start.json")
    if not d:
        return []
    modes = [m for m in ("cold", "warm") if m in d]
    label = {"cold": "`load(warmup=False)`", "warm": "`load()` (warms up)"}
    rows = [["load", *(f"{d[m]['load_s']:.2f} s" for m in modes)]]
    for call in ("feasible", "solve(k=1)"):
        rows.append(
            [
                f"`{call}`, worst first / warm call",
                *(
                    f"{_ratio(d[m][call]['worst'])} (n = {d[m][call]['n']}: "
                    f"{d[m][call]['first_ms']:.2f} vs {d[m][call]['warm_ms']:.2f} ms)"
                    for m in modes
                ),
            ]
        )
        rows.append(
            [f"`{call}`, median first / warm", *(f"{d[m][call]['median']:.2f}x" for m in modes)]
        )
    after = [f"{d[m]['feasible_after_other_work_ms']:.3f} ms" for m in modes]
    rows.append(["control: warm one-pose `feasible()` right after a `solve()`", *after])
    head = ["## Cold start", "", "`python benchmarks/cold_start.py --out benchmarks/results/"]
    head += ["cold_start.json [--no-warmup]`: the first call of each batch size from 1 to"]
    head += [f"{d[modes[0]]['max_rows']} after `load()`, against the faster of two more calls on"]
    head += [
        "the same poses. The control is what caches other work displaced cost a warm call.",
        "",
    ]
    return [*head, *_table(["", *(label[m] for m in modes)], rows), ""]


def _ratio(r: float) -> str:
    return f"{r:,.0f}x" if r >= 100 else f"{r:.2f}x"


def learning_curves_section() -> list[str]:
    d = _load("learning_curves.json")
    if not d:
        return []
    cls = [p for p in d["points"] if p["model"] == "classifier"]
    flow = [p for p in d["points"] if p["model"] == "flow"]
    rows = [
        [
            f"{p['labels']:,}",
            f"{p['steps']:,}",
            f"{p.get('batch', 1024):,}",
            f"{p['train_s']:.0f}",
            f"{p['near_tnr_at_tpr0.99']:.4f}",
            f"{p['near_tnr_at_tpr0.995']:.4f}",
            f"{p['box_tnr_at_tpr0.99']:.4f}",
            "reference" if p.get("reference") else "",
        ]
        for p in sorted(cls, key=lambda p: (p["labels"], p["steps"], p["train_s"]))
    ]
    head = ["## Learning curves", "", "`python benchmarks/learning_curves.py`: each point a"]
    head += ["training run of its own, asked what the product is asked (figure:"]
    head += ["[figures/learning_curves.png](figures/learning_curves.png)).", ""]
    out = [*head, "The classifier, TNR at a recall (near-arm and box sets):", ""]
    out += _table(
        ["labels", "steps", "batch", "train s", "near @0.99", "near @0.995", "box @0.99", ""], rows
    )
    rows = [
        [
            f"{p['steps']:,}",
            f"{p.get('lr', '-')}",
            f"{p['train_s']:.0f}",
            f"{p['solve_found']:.3f}",
            f"{p['solve_found_rounds4']:.3f}" if "solve_found_rounds4" in p else "-",
            "reference" if p.get("reference") else "",
        ]
        for p in sorted(flow, key=lambda p: (p["steps"], p["train_s"]))
    ]
    out += ["", f"The flow, `solve(k=1)` batched on {d['poses']:,} feasible near-arm poses:", ""]
    return out + _table(["steps", "lr", "train s", "found", "found, 4 rounds", ""], rows) + [""]


def render() -> str:
    robots = _robots()
    out = ["# Measured (2-core CPU, no GPU)", ""]
    out += ["Written by `python benchmarks/report.py` from the JSON in `benchmarks/results/`;"]
    out += ["do not edit by hand (`tests/test_benchmarks.py` checks it). Timings on this shared"]
    out += ["machine move by up to 2x between runs: compare ratios measured in the same run."]
    out += ["Figures recorded by hand before this page was generated are in CHANGELOG.md.", ""]
    out += robots_section(robots) + stages_section(robots)
    out += cold_start_section() + learning_curves_section()
    out += ["## Engines", "", "[engines.md](engines.md), written by `benchmarks/engines.py`."]
    out += ["", "[Back to the README](../README.md)"]
    return "\n".join(out) + "\n"


def snapshot(run: Path, revision: str, note: str | None) -> Path:
    """Keep ``run``'s headline as ``summary_<robot>.json``."""
    headline = json.loads((run / "summary.json").read_text())
    robot = _robot_of(run)
    data = {"robot": robot, "revision": revision, "summary": headline}
    if note:
        data["note"] = note
    path = RESULTS / f"summary_{robot}.json"
    path.write_text(json.dumps(data, indent=1) + "\n")
    return path


def _robot_of(run: Path) -> str:
    metrics = run / "eval" / "metrics.json"
    if not metrics.is_file():
        raise SystemExit(f"{run}: no eval/metrics.json (run `pipeline evaluate` first)")
    return str(json.loads(metrics.read_text())["robot"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 where the page differs")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--snapshot", type=Path, default=None, help="a run directory to keep")
    ap.add_argument("--revision", default=None, help="the git revision it was measured at")
    ap.add_argument("--note", default=None, help="one line on the run, shown under the table")
    a = ap.parse_args()
    if a.snapshot is not None:
        if not a.revision:
            raise SystemExit("--snapshot needs --revision (the code the run was measured with)")
        print(f"kept {snapshot(a.snapshot, a.revision, a.note)}")
    text = render()
    if a.check:
        same = a.out.is_file() and a.out.read_text() == text
        print(f"{a.out}: {'matches' if same else 'differs from'} benchmarks/results/")
        sys.exit(0 if same else 1)
    a.out.write_text(text)
    print(f"wrote {a.out}: {len(_robots())} robots, {text.count(chr(10))} lines")


if __name__ == "__main__":
    main()
