"""The two roles behind :class:`~pipeline.models.api.ReachabilityModel`, each a short contract.

- A :class:`FeasibilityModel` decides poses: the :class:`Classifier` (the default recipe)
  or the paper's :class:`DensityRule`, log p(x) >= rho_x (``recipe=paper``).
- An :class:`InverseSampler` draws joint candidates for poses: the :class:`FlowSampler`,
  p(q | x) (the default recipe), or the paper's :class:`LatentSampler`, I(x, z) with the
  latents kept where p(x, z) >= rho_c.

The facade picks one of each when it loads a model and delegates to them; solve()'s
rounds (:mod:`pipeline.solve`) draw through the sampler. Poses reaching a role are
already validated (:func:`pipeline.kinematics.pose.validate_poses`): float64 (N, 9).
``tests/models/test_roles.py`` holds one contract, parametrised over the four classes.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
import torch
from torch import nn

from pipeline.errors import DataError
from pipeline.models import inference as G

CHUNK_ROWS = 1 << 15  # rows per network pass: bounds the working set for any batch size


class FeasibilityModel(Protocol):
    """Decides validated poses. ``threshold``: the score at and above which a pose is
    feasible."""

    threshold: float
    cache: G.GraphCache

    def classify(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x (N, 9) -> (score (N,) float64, feasible (N,) bool), feasible == score >=
        threshold; a score of -inf is a proof of infeasibility (the reach bound)."""
        ...


class InverseSampler(Protocol):
    """Draws joint candidates for validated poses."""

    cache: G.GraphCache

    def draw(self, x: np.ndarray, k: int, streams, oversample: int, truncate: int) -> np.ndarray:
        """x (n, 9) -> (n, k, nq) float64 rad: k candidates per pose, unrefined. ``streams``
        carries the call's random streams (``.np``: NumPy, ``.torch``: a torch generator);
        ``oversample`` and ``truncate``: draws made per kept candidate, where a sampler
        uses them."""
        ...


class _GraphDecision:
    """A feasibility graph (x -> score, feasible): ONNX on the CPU through the engines of
    :class:`pipeline.models.inference.GraphCache`, its torch module on another device."""

    def __init__(self, graph: nn.Module, threshold: float, device: torch.device):
        self.cache, self.threshold, self.device = G.GraphCache(graph), threshold, device

    def classify(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.device.type != "cpu":
            return self._torch(x)
        run = self.cache.runner().run
        x32 = x.astype(np.float32)
        if 0 < len(x32) <= CHUNK_ROWS:  # one pass: the common case, kept cheap for one query
            score, ok = run({"x": x32})
            return _finite_scores(score).astype(np.float64), ok
        parts = [run({"x": x32[s : s + CHUNK_ROWS]}) for s in range(0, len(x32), CHUNK_ROWS)]
        if not parts:
            return np.zeros(0), np.zeros(0, bool)
        score = np.concatenate([_finite_scores(p[0]) for p in parts]).astype(np.float64)
        return score, np.concatenate([p[1] for p in parts])

    def _torch(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        graph = self.cache.graph
        with torch.inference_mode():
            xt = torch.as_tensor(x, dtype=torch.float32, device=self.device)
            parts = [graph(xt[s : s + CHUNK_ROWS])[0] for s in range(0, len(xt), CHUNK_ROWS)]
        score = torch.cat(parts).cpu().numpy().astype(np.float64) if parts else np.zeros(0)
        return score, score >= self.threshold


class Classifier(_GraphDecision):
    """The feasibility classifier (:mod:`pipeline.models.feasibility`): its ensemble logit,
    -inf beyond the reach bound, thresholded where it was calibrated."""

    def __init__(self, net: nn.Module, device: torch.device):
        super().__init__(G.FeasibilityGraph(net), float(net.threshold), device)


class DensityRule(_GraphDecision):
    """The paper's rule: log p(x) of the density net D, thresholded at rho_x."""

    def __init__(self, nets: nn.Module, rho_x: float, device: torch.device):
        super().__init__(G.DensityRuleGraph(nets, rho_x), float(rho_x), device)


class FlowSampler:
    """Draws of the flow p(q | x) (:mod:`pipeline.models.flow`), truncated to the joint
    limits ``lo``, ``hi`` (nq,) rad."""

    def __init__(self, flow: nn.Module, lo: np.ndarray, hi: np.ndarray, device: torch.device):
        self.flow, self.lo, self.hi, self.device = flow, lo, hi, device
        self.nq = len(lo)
        self.cache = G.GraphCache(G.FlowGraph(flow))

    def draw(self, x: np.ndarray, k: int, streams, oversample: int, truncate: int) -> np.ndarray:
        """Of ``truncate * k`` draws per pose the first k inside the limits are kept (the
        true p(q | x) has no mass outside them; the flow's mass there is error, and those
        draws, once clamped, converged far less often: 65% vs 86% within 5 LM iterations).
        Poses with fewer inside draws are filled with the clamped rest, in draw order. The
        latents come from ``streams.np``, so chunking does not change them; ``oversample``
        is unused."""
        n, d = len(x), truncate * k
        zn = streams.np.standard_normal((n * d, self.nq))
        if n * d <= CHUNK_ROWS:  # one pass: the common case (one query's few draws)
            q = self.sample(np.repeat(x, d, axis=0), zn)
        else:  # row chunks: one pose may hold 1e6 draws
            q = np.empty_like(zn)
            for s in range(0, n * d, CHUNK_ROWS):
                rows = np.arange(s, min(s + CHUNK_ROWS, n * d))
                q[rows] = self.sample(x[rows // d], zn[rows])
        q = q.reshape(n, d, self.nq)
        if truncate == 1:
            return np.minimum(np.maximum(q, self.lo), self.hi)  # np.clip's wrapper costs more
        inside = ((q >= self.lo) & (q <= self.hi)).all(axis=2)
        first = np.argsort(~inside, axis=1, kind="stable")[:, :k]  # inside first, draw order
        return np.clip(np.take_along_axis(q, first[:, :, None], axis=1), self.lo, self.hi)

    def sample(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The flow's q (M, nq) float64, unclamped, for poses x (M, 9) and latents z (M, nq):
        the exported graph on the CPU, the torch module on another device."""
        if self.device.type == "cpu":
            (q,) = self.cache.runner().run({"x": x.astype(np.float32), "z": z.astype(np.float32)})
            return _finite_q(q).astype(np.float64)
        with torch.inference_mode():
            t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=self.device)  # noqa: E731
            q = self.flow.sample(t(x), t(z), clamp=False).cpu().numpy().astype(np.float64)
            return _finite_q(q)


class LatentSampler:
    """The paper's inverse net I(x, z) (:mod:`pipeline.models.nets`): ``oversample * k``
    latents z ~ N(0, I) per pose, those with p(x, z) >= rho_c kept (in draw order), then
    the most likely of the rest, mapped through I."""

    def __init__(self, nets: nn.Module, rho_c: float, device: torch.device):
        self.nets, self.rho_c, self.device = nets, rho_c, device
        self.nq, self.latent_dim = int(nets.spec.nq), int(nets.spec.latent_dim)
        self.cache = G.GraphCache(G.InverseNetGraph(nets))

    @torch.inference_mode()
    def draw(self, x: np.ndarray, k: int, streams, oversample: int, truncate: int) -> np.ndarray:
        """``truncate`` is unused (a bounded I lies inside the limits by construction)."""
        n, K, dev = len(x), self.latent_dim, self.device
        xt = torch.as_tensor(x, dtype=torch.float32, device=dev)
        if K == 0:
            q = self.nets.inverse(xt, torch.zeros(n, 0, device=dev))
            return _finite_q(q[:, None, :].expand(n, k, self.nq).cpu().numpy().astype(np.float64))
        m = oversample * k
        z = torch.randn(n, m, K, generator=streams.torch).to(dev)
        xr = xt[:, None, :].expand(n, m, 9).reshape(n * m, 9)
        lp = self.nets.log_pxz(xr, z.reshape(n * m, K)).view(n, m)
        # passing latents first (in draw order), then the rest by density
        score = torch.where(lp >= self.rho_c, torch.full_like(lp, 1e9), lp)
        score = score - torch.arange(m, device=dev)[None] * 1e-3 * (lp >= self.rho_c)
        idx = torch.argsort(score, dim=1, descending=True)[:, :k]
        zk = torch.gather(z, 1, idx[:, :, None].expand(n, k, K))
        q = self.nets.inverse(
            xt[:, None, :].expand(n, k, 9).reshape(n * k, 9), zk.reshape(n * k, K)
        )
        return _finite_q(q.view(n, k, self.nq).cpu().numpy().astype(np.float64))


def _finite_scores(score: np.ndarray) -> np.ndarray:
    """``score`` unchanged, or one :class:`DataError` where it holds NaN or +inf (-inf is
    the reach bound's proof of infeasibility): never a NaN answer."""
    top = float(score.max()) if len(score) else 0.0  # NaN propagates through max
    if top != top or top == math.inf:
        raise DataError("feasibility graph: NaN or +inf scores (damaged weights?)")
    return score


def _finite_q(q: np.ndarray) -> np.ndarray:
    """``q`` unchanged, or one :class:`DataError` where it holds NaN or inf."""
    if not math.isfinite(float(q.sum(dtype=np.float64))):  # one reduction: NaN, inf propagate
        raise DataError("inverse graph: non-finite joint values (damaged weights?)")
    return q
