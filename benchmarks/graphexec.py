"""The compiled executor against ONNX Runtime by batch size: where EXEC_ROWS comes from.

    python benchmarks/graphexec.py [--run runs/default] [--rows 1 4 8 16 24 32 48 64]
        [--repeats 2000]

For each exported graph of the run (the classifier, the flow) and each row count: the
median us per call of the executor's program (:mod:`pipeline.graphexec`) and of a
one-thread ONNX Runtime session (what the runner uses up to SMALL_ROWS rows), timed in
alternating blocks of 100 calls so both see the same moments, their ratio, and the largest
difference of their outputs. Inputs: the encodings of random configurations' poses and
latents z ~ N(0, I).
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="runs/default")
    ap.add_argument("--rows", type=int, nargs="+", default=[1, 4, 8, 16, 24, 32, 48, 64])
    ap.add_argument("--repeats", type=int, default=2000)
    a = ap.parse_args()

    from pipeline import latency
    from pipeline.graphexec import Program
    from pipeline.models import engines as E
    from pipeline.models import inference as G
    from pipeline.models.api import ReachabilityModel

    model = ReachabilityModel.load(a.run, device="cpu")
    rng = np.random.default_rng(0)
    print(f"EXEC_ROWS = {G.EXEC_ROWS} (the runner's executor up to this many rows)")
    for name in G.GRAPHS:
        cache = model._graphs[name]
        data, widths = cache.runner().data, cache.graph.inputs
        session = E.session(data, 1)
        for n in a.rows:
            x = model.robot.fk(model.robot.sample_q(rng, n)).astype(np.float32)
            feeds = {"x": x}
            if "z" in widths:
                feeds["z"] = rng.standard_normal((n, widths["z"])).astype(np.float32)
            program = Program(data, n)
            ts = latency.alternating_blocks(
                {
                    "exec": lambda p=program, f=feeds: p.run(f),
                    "ort": lambda f=feeds, s=session: s.run(None, f),
                },
                a.repeats,
            )
            te, to = (float(np.median(ts[k])) * 1e3 for k in ("exec", "ort"))
            diff = max(
                float(
                    np.max(
                        np.abs(
                            np.nan_to_num(u.astype(float), neginf=0)
                            - np.nan_to_num(v.astype(float), neginf=0)
                        ),
                        initial=0,
                    )
                )
                for u, v in zip(program.run(feeds), session.run(None, feeds), strict=True)
            )
            print(
                f"{name:17s} rows {n:4d}: executor {te:8.1f} us, ONNX Runtime {to:8.1f} us, "
                f"ratio {te / to:.2f}; outputs differ by at most {diff:.1e}"
            )


if __name__ == "__main__":
    main()
