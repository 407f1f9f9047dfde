"""A conditional normalizing flow over joint solutions: p(q | x), the whole solution family.

A redundant arm reaches most poses x along a one-dimensional family of configurations (often
several branches). Babbling draws q uniformly, so p(q | x) spreads over that family; a flow
trained by maximum likelihood on (q, x) pairs samples all of it (IKFlow's idea), where an
MLP I(x, z) trained on exact-FK losses collapses the latent (every z gives the same q).

- **Coordinates.** Joint 1 of the arms we support turns the whole arm about base z, so
  turning a pose by an angle turns every solution's q1 by the same angle. The flow models
  u = (q1 - phi, q2..qn) with phi the wrist point's azimuth, conditioned on the canonical
  features of :mod:`pipeline.models.feasibility` (the pose seen in that turned frame). u1
  is wrapped to [-pi/2, 3pi/2): the reaching-forward (u1 ~ 0) and reaching-over (u1 ~ pi)
  branches both lie inside. The other joints are scaled to [-1, 1] by their limits.
- **Transforms.** ``layers`` affine couplings (RealNVP), each scaling and shifting half of
  the coordinates by an MLP of the other half and the condition, with a fixed permutation
  between layers; the log-scales are soft-clamped (``3 tanh(s / 3)``).
- **SoftFlow.** Babbled q lie exactly on the solution manifold (zero volume in joint space),
  so training adds Gaussian noise of a random scale c ~ U(0, ``noise_max``) to u and
  conditions on c; sampling uses c = 0 (Kim et al. 2020, as in IKFlow).

Shapes: x (N,9) poses (m, rotation columns), q (N,nq) rad, z (N,nq) latents.
"""

from __future__ import annotations

import math
from dataclasses import asdict, replace

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.kinematics.pose import POSE_DIM
from pipeline.models.feasibility import N_FEATURES, ArmGeometry, canonical_features
from pipeline.models.mlp import MLP
from pipeline.models.protocol import check_inputs, spec_from_dict
from pipeline.models.specs import FlowConfig

SCALE_CLAMP = 3.0
AXIS_EPS = 1e-30  # added to cos phi before atan2: phi = 0 on joint 1's axis, not NaN


def _wrap(a: torch.Tensor, low: float) -> torch.Tensor:
    """Angles a wrapped into [low, low + 2 pi)."""
    return torch.remainder(a - low, 2 * math.pi) + low


class Coupling(nn.Module):
    """One affine coupling: coordinates ``keep`` condition a scale and shift of ``move``."""

    def __init__(self, keep: torch.Tensor, move: torch.Tensor, cond: int, width: int, depth: int):
        super().__init__()
        self.register_buffer("keep", keep)
        self.register_buffer("move", move)
        for name in ("unsplit", "pick_keep", "pick_move"):  # derived from keep / move
            self.register_buffer(name, torch.empty(0), persistent=False)
        self.reorder()
        self.net = MLP(len(keep) + cond, 2 * len(move), width, depth, residual=True)
        last = self.net.net[-1]
        nn.init.zeros_(last.weight)  # start as the identity
        nn.init.zeros_(last.bias)

    def reorder(self) -> None:
        """After ``keep``/``move`` were set or loaded: ``unsplit``, the permutation that puts
        [u[keep], u[move]] back in order, and ``pick_keep`` (len(keep), nq), ``pick_move``
        (len(move), nq), the one-hot rows that select each half."""
        self.unsplit = torch.argsort(torch.cat([self.keep, self.move])).to(self.keep.device)
        eye = torch.eye(len(self.keep) + len(self.move), device=self.keep.device)
        self.pick_keep, self.pick_move = eye[self.keep], eye[self.move]

    def _st(self, kept: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(tanh(s / SCALE_CLAMP), t) from the kept coordinates (N, len(keep)): the
        soft-clamped log-scale is SCALE_CLAMP times the first."""
        h = self.net(torch.cat([kept, c], dim=1))
        n = len(self.move)  # a Python int: static slices in the exported graph (chunk() is not)
        return torch.tanh(h[:, :n] / SCALE_CLAMP), h[:, n:]

    def _join(self, u: torch.Tensor, moved: torch.Tensor) -> torch.Tensor:
        """u with its ``move`` coordinates replaced: a concatenation and one gather (no
        in-place indexing, which exports to a dozen graph nodes)."""
        return torch.cat([u[:, self.keep], moved], dim=1)[:, self.unsplit]

    def forward(self, u: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Data -> latent direction: (u', log|det du'/du| (N,))."""
        a, t = self._st(u[:, self.keep], c)
        s = SCALE_CLAMP * a
        return self._join(u, u[:, self.move] * torch.exp(s) + t), s.sum(1)

    def inverse(self, v: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """Latent -> data direction: v (N,nq) -> u (N,nq), conditioned on c (N,cond)."""
        return self.inverse_full(v, F.linear(c, *self.condition_layer()))

    def condition_layer(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The first layer's weight on the condition (width, cond) and its bias (width,)."""
        lin = self.net.net[0]
        return lin.weight[:, len(self.keep) :], lin.bias

    def inverse_full(self, v: torch.Tensor, hc: torch.Tensor) -> torch.Tensor:
        """:meth:`inverse` with the coordinates in order throughout (no gathers, no
        concatenation: half the graph nodes of the split form), ``hc`` (N,width) the first
        layer's condition part (c W_c^T + b, :meth:`condition_layer`). The first layer reads
        the kept half through its weight spread over all nq columns (zeros on the moved
        half); the last writes the log-scale and shift through weights spread over all nq
        rows (zeros on the kept half), so the kept coordinates see a scale exp(0) = 1 and a
        shift 0 and pass through bit for bit. The 1/SCALE_CLAMP inside the soft clamp is
        folded into the last layer. Spread weights are products with the one-hot rows:
        constants of an exported graph."""
        lin, last = self.net.net[0], self.net.net[-1]
        keep, move = self.pick_keep.to(v), self.pick_move.to(v)
        k, n = len(self.keep), len(self.move)  # Python ints: static slices in a graph
        h = torch.addmm(hc, v, (lin.weight[:, :k] @ keep).T)
        for mod in self.net.net[1:-1]:
            h = mod(h)
        scale = move.T / SCALE_CLAMP
        W = torch.cat([scale @ last.weight[:n], move.T @ last.weight[n:]])  # (2 nq, width)
        b = torch.cat([scale @ last.bias[:n], move.T @ last.bias[n:]])
        st = F.linear(h, W, b)
        nq = k + n
        return (v - st[:, nq:]) * torch.exp(-SCALE_CLAMP * torch.tanh(st[:, :nq]))


class IKFlow(nn.Module):
    """p(q | x): :meth:`log_prob` for training, :meth:`sample` (from latents) for solutions.
    Its spec is the ``train.flow`` config (``equivariant`` as resolved for the robot: see
    :func:`resolved_spec`); the joints are those of ``lower``/``upper``."""

    def __init__(
        self,
        spec: FlowConfig,
        geo: ArmGeometry,
        lower: np.ndarray,
        upper: np.ndarray,
        mean: np.ndarray | None = None,
        std: np.ndarray | None = None,
    ):
        super().__init__()
        self.spec, self.geo = spec, geo
        n = len(lower)
        self.input_widths = (POSE_DIM, n)
        f32 = lambda a: torch.as_tensor(np.asarray(a, np.float64), dtype=torch.float32)  # noqa: E731
        lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
        self.register_buffer("q_mid", f32((hi + lo) / 2))
        self.register_buffer("q_half", f32((hi - lo) / 2))
        self.register_buffer("lower", f32(lo))
        self.register_buffer("upper", f32(hi))
        self.register_buffer("mean", f32(np.zeros(N_FEATURES) if mean is None else mean))
        self.register_buffer("std", f32(np.ones(N_FEATURES) if std is None else std))
        g = torch.Generator().manual_seed(1234)  # fixed, so the permutations are part of the spec
        layers = []
        for i in range(spec.layers):
            perm = torch.randperm(n, generator=g) if i % 2 == 0 else None
            order = perm if perm is not None else torch.flip(layers[-1].order, [0])
            half = n // 2
            keep, move = order[:half].sort().values, order[half:].sort().values
            cp = Coupling(keep, move, N_FEATURES + 1, spec.width, spec.depth)
            cp.order = order
            layers.append(cp)
        self.couplings = nn.ModuleList(layers)

    # -- coordinates --
    def condition(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Poses x (N,9) -> (normalised canonical features (N, N_FEATURES), azimuth phi (N,))."""
        f, _ = canonical_features(x, self.geo)
        # from cos, sin phi; both are 0 for a wrist point on joint 1's axis, where the
        # exported graph's atan2 (Atan of sin / cos) would be NaN: 1e-30 makes it 0 there
        # and is lost in float32 everywhere else
        phi = torch.atan2(f[:, N_FEATURES - 2], f[:, N_FEATURES - 3] + AXIS_EPS)
        return (f - self.mean) / self.std, phi

    def to_u(self, q: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        """Joint angles q (N,nq) -> flow coordinates u (N,nq) (roughly in [-1, 1])."""
        u = (q - self.q_mid) / self.q_half
        if self.spec.equivariant:
            a = _wrap(q[:, 0] - phi, -math.pi / 2)  # [-pi/2, 3pi/2)
            u = torch.cat([((a - math.pi / 2) / math.pi)[:, None], u[:, 1:]], dim=1)
        return u

    def from_u(self, u: torch.Tensor, phi: torch.Tensor, clamp: bool = True) -> torch.Tensor:
        """Flow coordinates u (N,nq) -> q (N,nq) rad, clamped into the joint limits (or not:
        ``clamp=False`` shows which draws fell outside)."""
        q = u * self.q_half + self.q_mid
        if self.spec.equivariant:
            q1 = _wrap(phi + u[:, 0] * math.pi + math.pi / 2, -math.pi)
            q = torch.cat([q1[:, None], q[:, 1:]], dim=1)
        return torch.minimum(torch.maximum(q, self.lower), self.upper) if clamp else q

    # -- the flow --
    def _cond(self, feats: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
        if noise is None:
            c = torch.zeros_like(feats[:, :1])  # (shape from the data: traceable for export)
        else:
            c = noise[:, None] / max(self.spec.noise_max, 1e-12)
        return torch.cat([feats, c], dim=1)

    def log_prob_u(
        self, u: torch.Tensor, feats: torch.Tensor, noise: torch.Tensor | None = None
    ) -> torch.Tensor:
        """log p(u | x) (N,) in flow coordinates; ``noise`` (N,) the SoftFlow scale of u."""
        c = self._cond(feats, noise)
        logdet = torch.zeros(len(u), dtype=u.dtype, device=u.device)
        for cp in self.couplings:
            u, ld = cp(u, c)
            logdet = logdet + ld
        base = -0.5 * (u**2).sum(1) - 0.5 * u.shape[1] * math.log(2 * math.pi)
        return base + logdet

    def log_prob(self, q: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """log p(q | x) (N,) of joint angles (rad) given poses; up to the constant Jacobian
        of the joint scaling (the same for every q)."""
        feats, phi = self.condition(x)
        return self.log_prob_u(self.to_u(q, phi), feats)

    def infer(self, *inputs: torch.Tensor) -> torch.Tensor:
        """The protocol's inference (:mod:`pipeline.models.protocol`): :meth:`sample` of
        checked poses x (N,9) and latents z (N,nq), unclamped (as exported)."""
        check_inputs(self, inputs)
        return self.sample(*inputs, clamp=False)

    def sample(self, x: torch.Tensor, z: torch.Tensor, clamp: bool = True) -> torch.Tensor:
        """Poses x (N,9), latents z (N,nq) ~ N(0, I) -> joint solutions q (N,nq) rad."""
        feats, phi = self.condition(x)
        c = self._cond(feats, None)
        # every coupling's condition part in one matmul (the condition is the same for all)
        layers = [cp.condition_layer() for cp in self.couplings]
        W, b = torch.cat([w for w, _ in layers]), torch.cat([b for _, b in layers])
        hcs = F.linear(c, W, b).split(self.spec.width, dim=1)
        u = z
        for cp, hc in zip(reversed(self.couplings), reversed(hcs), strict=True):
            u = cp.inverse_full(u, hc)
        return self.from_u(u, phi, clamp)

    def nll(
        self, q: torch.Tensor, x: torch.Tensor, gen: torch.Generator | None = None
    ) -> torch.Tensor:
        """The SoftFlow training loss: mean -log p(u + c eps | x, c), c ~ U(0, noise_max)."""
        feats, phi = self.condition(x)
        u = self.to_u(q, phi)
        c = torch.rand(len(u), device=u.device, generator=gen) * self.spec.noise_max
        eps = torch.randn(u.shape, device=u.device, generator=gen)
        return -self.log_prob_u(u + c[:, None] * eps, feats, c).mean()

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        out = super().load_state_dict(state_dict, strict=strict, assign=assign)
        for cp in self.couplings:
            cp.reorder()
        return out


def fit(flow: IKFlow, batches, seed: int, on_step=None) -> dict:
    """Maximum likelihood (SoftFlow NLL) on ``flow.spec.steps`` batches of (q (B,nq), x
    (B,9)) numpy arrays; Adam with a cosine decay to 2% of ``flow.spec.lr``, gradients
    clipped at norm 10. Returns a report (steps, seconds, final loss)."""
    import time

    steps, lr = flow.spec.steps, flow.spec.lr
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(flow.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(1.0, i / max(1, steps))))
    )
    dev = flow.q_mid.device
    flow.train()
    t0, recent = time.perf_counter(), []
    for i, (qb, xb) in enumerate(batches):
        if i >= steps:
            break
        q = torch.as_tensor(qb, dtype=torch.float32, device=dev)
        x = torch.as_tensor(xb, dtype=torch.float32, device=dev)
        loss = flow.nll(q, x, gen if dev.type == "cpu" else None)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(flow.parameters(), 10.0)
        opt.step()
        sched.step()
        recent = [*recent[-99:], float(loss.detach())]
        if on_step is not None:
            on_step(i, recent[-1])
    flow.eval()
    return {
        "steps": min(i + 1, steps) if recent else 0,
        "seconds": time.perf_counter() - t0,
        "nll": float(np.mean(recent)) if recent else float("nan"),
    }


def first_joint_turns_about_z(chain) -> bool:
    """Whether joint 1 is revolute about the base z axis (the equivariant coordinates apply)."""
    from pipeline.kinematics.chain import REVOLUTE

    axis = chain.place_R[0] @ chain.axis[0]
    return int(chain.kind[0]) == REVOLUTE and abs(abs(float(axis[2])) - 1.0) < 1e-9


def resolved_spec(cfg: FlowConfig, chain) -> FlowConfig:
    """The ``train.flow`` config as the flow of this chain uses it: ``equivariant`` only
    where joint 1 turns about base z."""
    return replace(cfg, equivariant=cfg.equivariant and first_joint_turns_about_z(chain))


def to_blob(flow: IKFlow, report: dict) -> dict:
    """Plain data for ``model.pt`` (tensors, numbers, strings only)."""
    return {
        "spec": asdict(flow.spec),
        "geo": asdict(flow.geo),
        "state_dict": {k: v.detach().cpu() for k, v in flow.state_dict().items()},
        "report": dict(report),
    }


def from_blob(blob: dict) -> IKFlow:
    """Inverse of :func:`to_blob`; a mismatch raises ``TypeError``/``RuntimeError``."""
    geo = ArmGeometry.from_dict(blob["geo"])
    spec = spec_from_dict(FlowConfig, blob["spec"])
    sd = blob["state_dict"]
    flow = IKFlow(spec, geo, sd["lower"].numpy(), sd["upper"].numpy())
    flow.load_state_dict(sd)
    return flow.eval()


MIN_CANDIDATES = 4  # solve()'s candidates per pose and round, whatever k
# an arm without redundancy (nq <= 6): p(q | x) is a few discrete IK branches, which the
# flow fits loosely (raw samples 195-346 mm off); more candidates per round find them:
# solve(k=1) on 400 free poses 0.945 -> 0.995 -> 1.000 (UR5) and 0.980 -> 0.998 -> 0.998
# (Kinova) at 4 -> 8 -> 16 candidates
NONREDUNDANT_CANDIDATES = 16


def candidates_per_round(nq: int) -> int:
    """solve()'s fewest candidates per pose and round for an arm of ``nq`` joints."""
    return MIN_CANDIDATES if nq > 6 else NONREDUNDANT_CANDIDATES
