"""Algorithm 1's training step and per-epoch evaluation, as plain objects (no file I/O).

:class:`Trainer` holds F, I, D, their optimisers and the exact batched kinematics;
:meth:`Trainer.step` is one inner-loop body (a step on F and I with D fixed, then a step
on D). :func:`evaluate_epoch` computes the test losses, thresholds rho_x / rho_c, TPR/TNR
on a validation set and I(x, 0)'s pose error by exact FK. The stage
:mod:`pipeline.stages.train_nets` streams the data, records and writes the run.
"""

from __future__ import annotations

import math
import queue
import threading
from dataclasses import dataclass

import numpy as np
import torch

from pipeline.config import Config
from pipeline.errors import PipelineError
from pipeline.kinematics.pose import COL1, COL2, POS
from pipeline.models.losses import mmd, pose_error
from pipeline.models.nets import NetSpec, ReachabilityNets


def pick_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto``: CUDA when present (``cuda:<local_rank>`` under torchrun), else the CPU."""
    if name == "cuda" and not torch.cuda.is_available():
        raise PipelineError("train.device=cuda but no CUDA device is available")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        return torch.device("cuda", local_rank % max(1, torch.cuda.device_count()))
    return torch.device(name)


def net_spec(cfg: Config, nq: int) -> NetSpec:
    """The networks' spec from the config: nq joints, the robot's latent size, train.nets."""
    return NetSpec(nq=nq, latent_dim=cfg.robot.latent_dim, nets=cfg.train.nets)


def build_nets(
    cfg: Config, meta: dict, x_mean: np.ndarray, x_std: np.ndarray, chain=None
) -> ReachabilityNets:
    spec = net_spec(cfg, len(meta["joint_names"]))
    wrist = (
        chain.reach_bound().wrist_in_ee if chain is not None and spec.nets.wrist_feature else None
    )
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

    def __init__(
        self,
        cfg: Config,
        nets: ReachabilityNets,
        chain,
        device: torch.device,
        total_steps: int,
        world=None,
    ):
        from pipeline.kinematics.chain import TorchChain

        t = cfg.train
        self.cfg, self.nets, self.device = cfg, nets.to(device), device
        self.tc = TorchChain(chain, device=device, dtype=torch.float32)
        self.opt_fi = torch.optim.Adam([*nets.F.parameters(), *nets.I.parameters()], lr=t.lr_fi)
        self.opt_d = torch.optim.Adam(nets.D.parameters(), lr=t.lr_d)
        self.total_steps = max(1, total_steps)
        self.step_count = 0
        from pipeline.distributed import World

        self.world = world or World()  # torchrun: gradients averaged over ranks

    def _sync(self, params) -> None:
        from pipeline.distributed import average_gradients

        average_gradients(self.world, params)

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
            if w.fk > 0
            else torch.zeros((), device=q.device)
        )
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
        self._sync([*self.nets.F.parameters(), *self.nets.I.parameters()])
        self.opt_fi.step()
        self.nets.D.requires_grad_(True)
        # D
        ld = self.loss_d(q, x)
        self.opt_d.zero_grad(set_to_none=True)
        ld.backward()
        self._sync(list(self.nets.D.parameters()))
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

    Rt = torch.as_tensor(
        gram_schmidt(xte[:, COL1].cpu().numpy(), xte[:, COL2].cpu().numpy()),
        dtype=R.dtype,
        device=R.device,
    )
    pos = (p - xte[:, POS]).norm(dim=1)
    rot = rotation_log((Rt @ R.transpose(1, 2)).double()).norm(dim=1)
    out["inverse/pos_err_median_mm"] = float(pos.median()) * 1e3
    out["inverse/rot_err_median_deg"] = float(rot.median()) * 180 / math.pi
    nets.train()
    return out


def batched(fn, *tensors, size: int = 8192) -> torch.Tensor:
    return torch.cat(
        [fn(*(t[s : s + size] for t in tensors)) for s in range(0, tensors[0].shape[0], size)]
    )
