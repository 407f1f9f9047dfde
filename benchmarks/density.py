"""The density model alone: the effect of the noise on x (and of capacity) on TPR/TNR.

Trains D = B-NAF over x (9-D) only, for a fixed wall time per setting, on the training
split, with the paper's threshold (1% quantile of log p(x) on training poses), and scores
one or more labelled validation files (e.g. the paper's box and a near-arm cylinder).

    python benchmarks/density.py --data data/babble --validation data/validation.h5 \
        [--validation near.h5] [--noise 0.003 0.01 0.03] [--seconds 120]
"""

from __future__ import annotations

import argparse
import time

import h5py
import torch

from pipeline.data import shards as sh
from pipeline.models.density import BNAF


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="data/babble")
    ap.add_argument("--validation", action="append", default=None)
    ap.add_argument("--noise", type=float, nargs="+", default=[0.003, 0.01, 0.03])
    ap.add_argument("--hidden-factor", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=120)
    ap.add_argument("--batch", type=int, default=4096)
    a = ap.parse_args()
    torch.set_num_threads(2)
    m = sh.read_manifest(a.data)
    _, x = sh.read_split(m, "train", limit=1_000_000)
    x = torch.as_tensor(x)
    mu, sd = x.mean(0), x.std(0)
    vals = []
    for path in a.validation or ["data/validation.h5"]:
        with h5py.File(path) as f:
            vals.append((path, torch.as_tensor(f["x"][()]), torch.as_tensor(f["label"][()] == 1)))
    print(f"{'noise':>6} {'steps':>6} " + " ".join(f"{p[-24:]:>26}" for p, *_ in vals))
    for noise in a.noise:
        torch.manual_seed(0)
        D = BNAF(9, a.hidden_factor, 4, 1)
        opt = torch.optim.Adam(D.parameters(), 5e-3)
        t0, steps = time.perf_counter(), 0
        while time.perf_counter() - t0 < a.seconds:
            idx = torch.randint(0, len(x), (a.batch,))
            xb = (x[idx] + noise * torch.randn(a.batch, 9) - mu) / sd
            loss = -D.log_prob(xb).mean()
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(D.parameters(), 100.0)
            opt.step()
            steps += 1
        with torch.no_grad():
            rho = torch.quantile(D.log_prob((x[-20000:] - mu) / sd), 0.01)
            cells = []
            for _, xv, lv in vals:
                pred = D.log_prob((xv - mu) / sd) >= rho
                cells.append(
                    f"TPR {pred[lv].float().mean():.3f} TNR {(~pred[~lv]).float().mean():.3f}"
                )
        print(f"{noise:>6} {steps:>6} " + " ".join(f"{c:>26}" for c in cells), flush=True)


if __name__ == "__main__":
    main()
