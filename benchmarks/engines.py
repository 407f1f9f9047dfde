"""The inference engines against each other, on the classifier and the flow of one run.

    python benchmarks/engines.py [--run runs/default] [--rows 1 4 32 4096] [--repeats 400]
        [--engines executor ort ort-dynamo openvino aoti eager] [--out FILE.json]

Per graph and row count: the median us per call of each engine, timed in alternating
blocks (``pipeline.latency.alternating_blocks``) so all of them see the same moments,
their ratio to the executor, and the largest difference of their outputs from torch eager.
One thread up to 256 rows and two above them, as the runner uses them.

- ``executor``: this package's compiled executor (``pipeline/graphexec/``) on the
  TorchScript export (what ``feasible()`` and ``solve()`` run up to 32 rows);
- ``ort``: ONNX Runtime's public ``InferenceSession.run`` on the TorchScript export;
- ``ort-dynamo``: the same on ``torch.onnx.export(..., dynamo=True)`` (needs onnxscript);
- ``openvino``: OpenVINO's CPU plugin on the TorchScript export (``pip install openvino``);
- ``aoti``: torch's AOTInductor (``torch._inductor.aoti_compile_and_package``), CPU;
- ``eager``: the torch modules themselves.

An engine that is not installed, or fails to build a graph, is one line and left out.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def _feeds(model, graph, rows: int, rng) -> dict[str, np.ndarray]:
    x = model.robot.fk(model.robot.sample_q(rng, rows)).astype(np.float32)
    feeds = {"x": x}
    if "z" in graph.inputs:
        feeds["z"] = rng.standard_normal((rows, graph.inputs["z"])).astype(np.float32)
    return feeds


def _ort(data: bytes, threads: int):
    from pipeline.models.engines import OnnxRuntime

    return OnnxRuntime(data, threads).run


def _dynamo(graph) -> bytes:
    import copy

    src = copy.deepcopy(graph).cpu().float().eval()
    args = tuple(torch.zeros(2, d) for d in src.inputs.values())
    dims = {n: {0: torch.export.Dim("n", min=1, max=1 << 20)} for n in src.inputs}
    prog = torch.onnx.export(
        src,
        args,
        dynamo=True,
        dynamic_shapes=dims,
        input_names=list(src.inputs),
        output_names=list(src.outputs),
        verbose=False,
    )
    path = Path(tempfile.mkdtemp()) / "g.onnx"
    prog.save(str(path))
    return path.read_bytes()


def _openvino(data: bytes, threads: int):
    import openvino as ov

    path = Path(tempfile.mkdtemp()) / "g.onnx"
    path.write_bytes(data)
    core = ov.Core()
    compiled = core.compile_model(
        core.read_model(str(path)), "CPU", {"INFERENCE_NUM_THREADS": threads, "NUM_STREAMS": 1}
    )
    req = compiled.create_infer_request()
    outs = compiled.outputs

    def run(f):
        res = req.infer(f)
        return [res[o] for o in outs]

    return run


def _aoti(graph):
    import copy

    src = copy.deepcopy(graph).cpu().float().eval()
    args = tuple(torch.zeros(8, d) for d in src.inputs.values())
    n = torch.export.Dim("n", min=1, max=1 << 20)
    dims = {name: {0: n} for name in src.inputs}
    with torch.no_grad():
        ep = torch.export.export(src, args, dynamic_shapes=dims)
        path = torch._inductor.aoti_compile_and_package(
            ep, package_path=str(Path(tempfile.mkdtemp()) / "g.pt2")
        )
    fn = torch._inductor.aoti_load_package(path)

    def run(f):
        with torch.no_grad():
            out = fn(*(torch.from_numpy(f[k]) for k in src.inputs))
        return [o.numpy() for o in (out if isinstance(out, list | tuple) else [out])]

    return run


def _eager(graph):
    src = graph.cpu().float().eval()

    def run(f):
        with torch.inference_mode():
            out = src(*(torch.from_numpy(f[k]) for k in src.inputs))
        return [o.numpy() for o in (out if isinstance(out, tuple) else (out,))]

    return run


def _builders(graph, data: bytes, dynamo: bytes | None, rows: int, threads: int) -> dict:
    from pipeline.graphexec import Program

    return {
        "executor": lambda: Program(data, rows).run,
        "ort": lambda: _ort(data, threads),
        "ort-dynamo": lambda: _ort(dynamo, threads) if dynamo else None,
        "openvino": lambda: _openvino(data, threads),
        "aoti": lambda: _aoti(graph),
        "eager": lambda: _eager(graph),
    }


def _diff(a: list, b: list) -> float:
    d = 0.0
    for u, v in zip(a, b, strict=False):
        u = np.nan_to_num(np.asarray(u, float), neginf=0, posinf=0)
        v = np.nan_to_num(np.asarray(v, float), neginf=0, posinf=0)
        d = max(d, float(np.max(np.abs(u - v), initial=0)))
    return d


def measure(model, name: str, rows_list, engines, repeats: int, rng) -> list[dict]:
    from pipeline import latency
    from pipeline.models import inference as G

    cache = model._graphs[name]
    graph, data = cache.graph, cache.runner().data
    dynamo = None
    if "ort-dynamo" in engines:
        try:
            dynamo = _dynamo(graph)
        except Exception as e:  # an engine's own failure: reported, left out
            print(f"{name}: dynamo export failed ({type(e).__name__}: {str(e)[:120]})")
    nodes = {"torchscript": _nodes(data), "dynamo": _nodes(dynamo) if dynamo else None}
    print(
        f"{name}: ONNX nodes, TorchScript export {nodes['torchscript']}, dynamo {nodes['dynamo']}"
    )
    built_aoti = None
    rows_out = []
    for rows in rows_list:
        threads = 1 if rows <= G.SMALL_ROWS else 2
        torch.set_num_threads(threads)
        feeds = _feeds(model, graph, rows, rng)
        fns, build_s = {}, {}
        for eng, make in _builders(graph, data, dynamo, rows, threads).items():
            if eng not in engines:
                continue
            try:
                t = time.perf_counter()
                if eng == "aoti":
                    built_aoti = built_aoti or make()
                    fn = built_aoti
                else:
                    fn = make()
                if fn is None:
                    continue
                fn(feeds)
                build_s[eng] = time.perf_counter() - t
                fns[eng] = fn
            except Exception as e:
                print(f"{name} rows {rows}: {eng} left out ({type(e).__name__}: {str(e)[:120]})")
        ref = _eager(graph)(feeds)
        n_rep = max(20, repeats // max(1, rows // 32))
        ts = latency.alternating_blocks(
            {k: (lambda f=fn, x=feeds: f(x)) for k, fn in fns.items()}, n_rep
        )
        med = {k: float(np.median(v)) * 1e3 for k, v in ts.items()}
        base = med.get("executor")
        row = {
            "graph": name,
            "rows": rows,
            "threads": threads,
            "us": med,
            "vs_executor": {k: v / base for k, v in med.items()} if base else None,
            "max_diff_vs_eager": {k: _diff(fns[k](feeds), ref) for k in fns},
            "build_s": build_s,
        }
        rows_out.append(row)
        cells = ", ".join(
            f"{k} {v:.1f} us" + (f" ({v / base:.2f}x)" if base and k != "executor" else "")
            for k, v in med.items()
        )
        print(f"{name:17s} rows {rows:5d} ({threads} thr): {cells}")
    return rows_out


def _nodes(data: bytes | None) -> int | None:
    if not data:
        return None
    import onnx

    return len(onnx.load_from_string(data).graph.node)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="runs/default")
    ap.add_argument("--rows", type=int, nargs="+", default=[1, 4, 32, 4096])
    ap.add_argument("--repeats", type=int, default=400)
    ap.add_argument(
        "--engines",
        nargs="+",
        default=["executor", "ort", "ort-dynamo", "openvino", "aoti", "eager"],
    )
    ap.add_argument("--out", default=None, help="write the figures as JSON here")
    ap.add_argument("--md", default=None, help="write the Markdown tables here (docs/engines.md)")
    a = ap.parse_args()

    from pipeline.models import inference as G
    from pipeline.models.api import ReachabilityModel

    model = ReachabilityModel.load(a.run, device="cpu")
    rng = np.random.default_rng(0)
    results = []
    for name in G.GRAPHS:
        results += measure(model, name, a.rows, set(a.engines), a.repeats, rng)
    if a.out:
        Path(a.out).write_text(json.dumps(results, indent=1))
        print(f"wrote {a.out}")
    if a.md:
        Path(a.md).write_text(markdown(results, a.run))
        print(f"wrote {a.md}")


def markdown(results: list[dict], run: str) -> str:
    """docs/engines.md from the figures: one table per graph, us per call by rows."""
    engines = list(dict.fromkeys(k for r in results for k in r["us"]))
    out = [
        "# Inference engines, measured",
        "",
        "Written by `python benchmarks/engines.py --run "
        f"{run} --out benchmarks/results/engines.json --md docs/engines.md` from its JSON:",
        "median us per call in alternating blocks (all engines at the same moments), one",
        "thread up to 256 rows and two above, on this 2-core CPU machine; in brackets the",
        "ratio to the executor. The largest output difference from torch eager is in the JSON.",
        "",
    ]
    for graph in dict.fromkeys(r["graph"] for r in results):
        out += [
            f"## {graph}",
            "",
            "| rows | " + " | ".join(engines) + " |",
            "|---" * (len(engines) + 1) + "|",
        ]
        for r in (r for r in results if r["graph"] == graph):
            cells = []
            for e in engines:
                v, ratio = r["us"].get(e), (r["vs_executor"] or {}).get(e)
                cells.append(
                    "-"
                    if v is None
                    else f"{v:.1f}" + (f" ({ratio:.2f}x)" if ratio and e != "executor" else "")
                )
            out.append(f"| {r['rows']} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    main()
