"""Stage ``train``: forward F, inverse I and B-NAF density D trained jointly (Algorithm 1).

Per batch: a step on F and I with D fixed (losses L_q, L_c, L_z, forward fit, and, beyond
the paper, exact-FK pose errors), then a step on D (negative log-likelihood of
[x + noise, z_hat]). Per epoch: test-split losses, thresholds rho_x / rho_c (1% quantile
of the training split), TPR/TNR on the validation set with the previous epoch's
threshold (as the paper), inverse-map error by exact FK; a checkpoint for ``--resume``.
Batches stream from the shards; nothing holds the whole data set in memory.
"""

from __future__ import annotations

import json
import math
import queue
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pipeline.config import Config
from pipeline.data import shards as sh
from pipeline.errors import DataError, PipelineError
from pipeline.models.losses import mmd, pose_error
from pipeline.models.nets import NetSpec, ReachabilityNets
from pipeline.progress import Progress

CHECKPOINT = "checkpoint.pt"
MODEL = "model.pt"


def pick_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise PipelineError("train.device=cuda but no CUDA device is available")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def build_nets(cfg: Config, meta: dict, x_mean: np.ndarray, x_std: np.ndarray,
               chain=None) -> ReachabilityNets:  # fmt: skip
    n = cfg.train.nets
    spec = NetSpec(
        nq=len(meta["joint_names"]), latent_dim=cfg.robot.latent_dim, f_width=n.f_width,
        f_layers=n.f_layers, i_width=n.i_width, i_layers=n.i_layers, residual=n.residual,
        bounded=n.bounded, d_hidden_factor=n.d_hidden_factor, d_layers=n.d_layers,
        d_flows=n.d_flows, wrist_feature=n.wrist_feature,
    )  # fmt: skip
    wrist = chain.reach_bound()[1] if chain is not None and n.wrist_feature else None
    return ReachabilityNets(
        spec, np.array(meta["lower"]), np.array(meta["upper"]), x_mean, x_std, wrist
    )


class Prefetch:
    """Read batches from the shards in a background thread (h5py releases the GIL while
    reading), so the training step never waits on I/O."""

    def __init__(self, it, depth: int = 4):
        self.q: queue.Queue = queue.Queue(depth)
        self._err: BaseException | None = None
        self._t = threading.Thread(target=self._run, args=(it,), daemon=True)
        self._t.start()

    def _run(self, it) -> None:
        try:
            for item in it:
                self.q.put(item)
        except BaseException as e:
            self._err = e
        self.q.put(None)

    def __iter__(self):
        while True:
            item = self.q.get()
            if item is None:
                if self._err is not None:
                    raise self._err
                return
            yield item


@dataclass
class StepLosses:
    total: float
    q: float
    c: float
    z: float
    fwd: float
    fk: float
    fk_random: float
    d: float


class Trainer:
    """Holds the nets, optimisers and the exact kinematics; :meth:`step` is Algorithm 1's
    inner loop body."""

    def __init__(self, cfg: Config, nets: ReachabilityNets, chain, device: torch.device,
                 total_steps: int):  # fmt: skip
        from pipeline.kinematics.chain import TorchChain

        t = cfg.train
        self.cfg, self.nets, self.device = cfg, nets.to(device), device
        self.tc = TorchChain(chain, device=device, dtype=torch.float32)
        self.opt_fi = torch.optim.Adam([*nets.F.parameters(), *nets.I.parameters()], lr=t.lr_fi)
        self.opt_d = torch.optim.Adam(nets.D.parameters(), lr=t.lr_d)
        self.total_steps = max(1, total_steps)
        self.step_count = 0

    def lr_factor(self) -> float:
        if self.cfg.train.lr_schedule == "constant":
            return 1.0
        frac = min(1.0, self.step_count / self.total_steps)
        return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * frac))

    def losses_fi(self, q: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, dict]:
        nets, w = self.nets, self.cfg.train.loss
        K = nets.latent_dim
        xn, qn = nets.norm_x(x), nets.norm_q(q)
        x_f, z_hat = nets.forward_map(q)
        qn_hat = nets.inverse_norm(xn, z_hat)
        q_hat = nets.denorm_q(qn_hat)
        x_bar, z_bar = nets.forward_map(q_hat)
        parts = {
            "q": torch.mean((qn_hat - qn) ** 2),
            "c": torch.mean((torch.cat([x_bar, z_bar], 1) - torch.cat([xn, z_hat], 1)) ** 2),
            "fwd": torch.mean((x_f - xn) ** 2),
        }
        m = min(w.mmd_samples, q.shape[0])
        if K > 0 and w.z > 0:
            z_ref = torch.randn(m, K, device=q.device)
            parts["z"] = mmd(torch.cat([xn[:m], z_hat[:m]], 1), torch.cat([xn[:m], z_ref], 1))
        else:
            parts["z"] = torch.zeros((), device=q.device)
        parts["fk"] = (
            pose_error(self.tc.fk_pose(q_hat), x, w.rot_weight).mean()
            if w.fk > 0 else torch.zeros((), device=q.device)
        )  # fmt: skip
        if w.fk_random > 0:
            z_r = torch.randn(q.shape[0], K, device=q.device)
            z_r[: q.shape[0] // 4] = 0.0  # the API's default latent is trained explicitly
            q_r = nets.denorm_q(nets.inverse_norm(xn, z_r))
            parts["fk_random"] = pose_error(self.tc.fk_pose(q_r), x, w.rot_weight).mean()
        else:
            parts["fk_random"] = torch.zeros((), device=q.device)
        total = sum(getattr(w, k) * v for k, v in parts.items())
        return total, parts

    def loss_d(self, q: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        nets = self.nets
        with torch.no_grad():
            _, z_hat = nets.forward_map(q)
            xn = nets.norm_x(x + self.cfg.train.x_noise * torch.randn_like(x))
        return -nets.D.log_prob(torch.cat([xn, z_hat], 1)).mean()

    def step(self, q: torch.Tensor, x: torch.Tensor) -> StepLosses:
        f = self.lr_factor()
        for opt, base in ((self.opt_fi, self.cfg.train.lr_fi), (self.opt_d, self.cfg.train.lr_d)):
            for g in opt.param_groups:
                g["lr"] = base * f
        # F and I with D fixed (on the first batch_size rows; D may take more, it is cheap)
        b = self.cfg.train.batch_size
        self.nets.D.requires_grad_(False)
        total, parts = self.losses_fi(q[:b], x[:b])
        self.opt_fi.zero_grad(set_to_none=True)
        total.backward()
        self.opt_fi.step()
        self.nets.D.requires_grad_(True)
        # D
        ld = self.loss_d(q, x)
        self.opt_d.zero_grad(set_to_none=True)
        ld.backward()
        torch.nn.utils.clip_grad_norm_(self.nets.D.parameters(), 100.0)
        self.opt_d.step()
        self.step_count += 1
        vals = {k: float(v.detach()) for k, v in parts.items()}
        return StepLosses(total=float(total.detach()), d=float(ld.detach()), **vals)


@torch.no_grad()
def evaluate_epoch(trainer: Trainer, ev: dict, prev: dict | None) -> dict:
    """Test losses, thresholds, validation TPR/TNR (previous and current thresholds),
    and I(x, 0)'s pose error by exact FK on the fixed test sample."""
    nets, cfg = trainer.nets, trainer.cfg
    nets.eval()
    qte, xte = ev["q_test"], ev["x_test"]
    _, parts = trainer.losses_fi(qte, xte)
    out = {f"test/L_{k}": float(v) for k, v in parts.items()}
    out["test/L_d"] = float(trainer.loss_d(qte, xte))
    _, z_tr = nets.forward_map(ev["q_train"])
    lpx_tr = batched(nets.log_px, ev["x_train"])
    lpxz_tr = batched(lambda a, b: nets.log_pxz(a, b), ev["x_train"], z_tr)
    qt = cfg.train.threshold_quantile
    out["rho_x"] = float(torch.quantile(lpx_tr, qt))
    out["rho_c"] = float(torch.quantile(lpxz_tr, qt))
    lpx_te = batched(nets.log_px, xte)
    if ev.get("x_val") is not None:
        lpv = batched(nets.log_px, ev["x_val"])
        lab = ev["label_val"]
        for tag, rho in (("", (prev or out)["rho_x"]), ("_now", out["rho_x"])):
            pred = lpv >= rho
            out[f"val/TPR{tag}"] = float(pred[lab].float().mean()) if lab.any() else float("nan")
            out[f"val/TNR{tag}"] = (
                float((~pred[~lab]).float().mean()) if (~lab).any() else float("nan")
            )
    out["test/TPR"] = float((lpx_te >= out["rho_x"]).float().mean())
    z0 = torch.zeros(xte.shape[0], nets.latent_dim, device=xte.device)
    q0 = nets.inverse(xte, z0)
    R, p = trainer.tc.fk(q0)
    from pipeline.kinematics.chain import rotation_log
    from pipeline.kinematics.pose import gram_schmidt

    Rt = torch.as_tensor(gram_schmidt(xte[:, 3:6].cpu().numpy(), xte[:, 6:9].cpu().numpy()),
                         dtype=R.dtype, device=R.device)  # fmt: skip
    pos = (p - xte[:, :3]).norm(dim=1)
    rot = rotation_log((Rt @ R.transpose(1, 2)).double()).norm(dim=1)
    out["inverse/pos_err_median_mm"] = float(pos.median()) * 1e3
    out["inverse/rot_err_median_deg"] = float(rot.median()) * 180 / math.pi
    nets.train()
    return out


def batched(fn, *tensors, size: int = 8192) -> torch.Tensor:
    return torch.cat(
        [fn(*(t[s : s + size] for t in tensors)) for s in range(0, tensors[0].shape[0], size)]
    )


def load_validation(
    cfg: Config, nq: int, device
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    from pipeline.stages.negatives import read_validation

    path = Path(cfg.paths.validation)
    if not path.is_file():
        print(
            f"train: no validation file at {path}: TPR/TNR on negatives are skipped",
            file=sys.stderr,
        )
        return None, None
    v = read_validation(path, nq)
    if v["attrs"].get("robot") not in (None, cfg.robot.name):
        raise PipelineError(
            f"{path}: validation set is for robot {v['attrs'].get('robot')!r}, not {cfg.robot.name!r}"
        )
    m = min(len(v["x"]), cfg.train.validation_max)
    x = torch.as_tensor(v["x"][:m], dtype=torch.float32, device=device)
    return x, torch.as_tensor(v["label"][:m] == 1, device=device)


def save_model(path: Path, nets: ReachabilityNets, cfg: Config, metrics: dict, meta: dict) -> None:
    """Self-contained model: weights, normalisation, thresholds, latent size, robot, config."""
    import os

    blob = {
        "format_version": 1, "spec": nets.spec.to_dict(),
        "state_dict": {k: v.cpu() for k, v in nets.state_dict().items()},
        "rho_x": metrics["rho_x"], "rho_c": metrics["rho_c"], "latent_dim": nets.latent_dim,
        "robot": cfg.robot.name, "ee_frame": cfg.robot.ee_frame,
        "joint_names": meta["joint_names"], "config": cfg.to_dict(),
    }  # fmt: skip
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def run(cfg: Config) -> dict:
    """Train; writes model.pt, checkpoint.pt, config.yaml, metrics.json, curves, recordings."""
    from omegaconf import OmegaConf

    from pipeline.kinematics.robot import load_robot
    from pipeline.recording.recorder import open_recorders

    t = cfg.train
    run_dir = Path(cfg.paths.run)
    if run_dir.exists() and not run_dir.is_dir():
        raise PipelineError(f"--run {run_dir}: is a file, expected a directory")
    manifest = sh.read_manifest(Path(cfg.paths.babble))
    if manifest.meta.get("robot") != cfg.robot.name:
        raise PipelineError(
            f"{cfg.paths.babble}: shards are for robot {manifest.meta.get('robot')!r}, config says {cfg.robot.name!r}"
        )
    if manifest.count("train") < t.batch_size * t.d_batch_factor:
        raise PipelineError(
            f"training split has {manifest.count('train')} rows, fewer than one batch "
            f"({t.batch_size} x d_batch_factor {t.d_batch_factor})"
        )
    device = pick_device(t.device)
    if device.type == "cpu":
        torch.set_num_threads(t.threads)
    torch.manual_seed(t.seed)
    robot = load_robot(cfg.robot)
    run_dir.mkdir(parents=True, exist_ok=True)

    q_tr, x_tr = sh.read_split(manifest, "train", limit=t.eval_samples)
    q_te, x_te = sh.read_split(manifest, "test", limit=t.eval_samples)
    if len(q_te) == 0:
        raise DataError(f"{cfg.paths.babble}: the test split is empty (babble.test_fraction=0?)")
    x_mean, x_std = x_tr.mean(0), x_tr.std(0) + 1e-6
    f32 = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)  # noqa: E731
    ev = {"q_train": f32(q_tr), "x_train": f32(x_tr), "q_test": f32(q_te), "x_test": f32(x_te)}
    ev["x_val"], ev["label_val"] = load_validation(cfg, robot.nq, device)

    rows = t.batch_size * t.d_batch_factor
    steps_per_epoch = t.steps_per_epoch or max(1, manifest.count("train") // rows)
    nets = build_nets(cfg, manifest.meta, x_mean, x_std, robot.chain)
    trainer = Trainer(cfg, nets, robot.chain, device, steps_per_epoch * t.epochs)
    history: list[dict] = []
    start_epoch = 0
    ckpt_path = run_dir / CHECKPOINT
    if cfg.resume:
        if not ckpt_path.is_file():
            raise PipelineError(f"--resume: no {CHECKPOINT} in {run_dir}")
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        nets.load_state_dict(ck["state_dict"])
        trainer.opt_fi.load_state_dict(ck["opt_fi"])
        trainer.opt_d.load_state_dict(ck["opt_d"])
        trainer.step_count, start_epoch, history = ck["step"], ck["epoch"] + 1, ck["history"]
        torch.set_rng_state(ck["torch_rng"])
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(cfg.to_dict())))

    rec = open_recorders(run_dir, "train", robot)
    fixed = x_te[: t.record_poses].astype(np.float64)
    for k, xk in enumerate(fixed):
        rec.target(f"pose{k}", xk)
    for h in history:  # a resumed run's recordings hold the whole history
        _record_epoch(rec, h)

    rng = np.random.default_rng([t.seed, start_epoch])
    t0 = time.perf_counter()
    samples = 0
    for epoch in range(start_epoch, t.epochs):
        rows = t.batch_size * t.d_batch_factor
        batches = (
            _cycle(manifest, rows, rng, t.steps_per_epoch) if t.steps_per_epoch
            else sh.iter_batches(manifest, "train", rows, rng)
        )  # fmt: skip
        run_loss = []
        with Progress(steps_per_epoch, f"train epoch {epoch + 1}/{t.epochs}", unit="steps") as bar:
            for i, (qb, xb) in enumerate(Prefetch(batches)):
                if i >= steps_per_epoch:
                    break
                losses = trainer.step(f32(qb), f32(xb))
                samples += min(len(qb), t.batch_size)
                run_loss.append(losses)
                if trainer.step_count % 25 == 0:
                    rate = samples / (time.perf_counter() - t0)
                    rec.scalars({f"train/{k}": v for k, v in vars(losses).items()}
                                | {"lr/fi": t.lr_fi * trainer.lr_factor(),
                                   "lr/d": t.lr_d * trainer.lr_factor(),
                                   "throughput/samples_per_s": rate}, trainer.step_count)  # fmt: skip
                bar.postfix = f"L_fk {losses.fk_random:.2e} L_d {losses.d:.2f}"
                bar.advance(1)
        m = evaluate_epoch(trainer, ev, history[-1] if history else None)
        m.update({"epoch": epoch, "step": trainer.step_count, "seconds": time.perf_counter() - t0})
        with torch.no_grad():
            z0 = torch.zeros(len(fixed), nets.latent_dim, device=device)
            m["_poses_q"] = nets.inverse(f32(fixed), z0).cpu().numpy().tolist()
        history.append(m)
        _record_epoch(rec, m)
        _print_epoch(m)
        save_model(run_dir / MODEL, nets, cfg, m, manifest.meta)
        torch.save({"state_dict": nets.state_dict(), "opt_fi": trainer.opt_fi.state_dict(),
                    "opt_d": trainer.opt_d.state_dict(), "step": trainer.step_count,
                    "epoch": epoch, "history": history, "torch_rng": torch.get_rng_state()},
                   ckpt_path)  # fmt: skip
    rec.close()
    final = {k: v for k, v in history[-1].items() if not k.startswith("_")}
    final["device"] = str(device)
    final["train_samples_per_s"] = samples / max(time.perf_counter() - t0, 1e-9)
    (run_dir / "metrics.json").write_text(json.dumps(final, indent=1))
    curves = [{k: v for k, v in h.items() if not k.startswith("_")} for h in history]
    (run_dir / "curves.json").write_text(json.dumps(curves, indent=1))
    return final


def _cycle(manifest, rows: int, rng, steps: int):
    n = 0
    while True:
        for b in sh.iter_batches(manifest, "train", rows, rng):
            yield b
            n += 1
            if n >= steps:
                return


def _record_epoch(rec, m: dict) -> None:
    """Log one epoch's metrics and the robot in I(x, 0)'s configuration for each fixed pose."""
    rec.scalars({k: v for k, v in m.items() if not k.startswith("_") and k not in ("epoch", "step")},
                m["step"])  # fmt: skip
    for k, qk in enumerate(m.get("_poses_q", [])):
        rec.robot(f"pose{k}", np.array(qk), m["epoch"], m["step"])


def _print_epoch(m: dict) -> None:
    val = f"val TPR {m['val/TPR']:.3f} TNR {m['val/TNR']:.3f} | " if "val/TPR" in m else ""
    print(
        f"epoch {m['epoch'] + 1}: test L_q {m['test/L_q']:.4f} L_d {m['test/L_d']:.3f} | {val}"
        f"test TPR {m['test/TPR']:.3f} | I(x,0) median {m['inverse/pos_err_median_mm']:.1f} mm "
        f"{m['inverse/rot_err_median_deg']:.1f} deg | {m['seconds']:.0f} s",
        file=sys.stdout, flush=True,
    )  # fmt: skip
