"""The three networks and their normalisation, as one module saved in ``model.pt``.

- F: q -> (x, z), I: (x, z) -> q (MLPs), D: B-NAF density over xi = [x, z].
- Joint vectors are normalised to [-1, 1] by the joint limits; poses by the mean/std of the
  training split. D works in normalised coordinates; :meth:`log_px` converts back to the
  density of raw x (m, rotation columns) by the constant Jacobian of the normalisation.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from pipeline.kinematics.pose import COL1, COL2, POS, POSE_DIM
from pipeline.models.density import BNAF
from pipeline.models.mlp import MLP
from pipeline.models.protocol import check_inputs
from pipeline.models.specs import NetsConfig


@dataclass(frozen=True)
class NetSpec:
    """What the networks are: joints, latent size and the architecture (``train.nets``).

    Saved in ``model.pt`` as one flat dict (:meth:`to_dict`)."""

    nq: int
    latent_dim: int
    nets: NetsConfig

    def to_dict(self) -> dict:
        return {"nq": self.nq, "latent_dim": self.latent_dim, **asdict(self.nets)}

    @classmethod
    def from_dict(cls, d: dict) -> NetSpec:
        """Inverse of :meth:`to_dict`; unknown or mistyped keys raise ``TypeError``."""
        d = dict(d)
        nq, k = int(d.pop("nq")), int(d.pop("latent_dim"))
        return cls(nq, k, NetsConfig(**d))


class ReachabilityNets(nn.Module):
    """The paper's networks: F (q -> x, z), I (x, z -> q) and the B-NAF density D over
    (x, z). Its spec's architecture is the ``train.nets`` config; the protocol's
    :meth:`infer` is I(x, z)."""

    def __init__(
        self,
        spec: NetSpec,
        lower: np.ndarray,
        upper: np.ndarray,
        x_mean: np.ndarray,
        x_std: np.ndarray,
        wrist: np.ndarray | None = None,
    ):
        super().__init__()
        self.spec = spec
        self.input_widths = (POSE_DIM, spec.latent_dim)
        K, nq, n = spec.latent_dim, spec.nq, spec.nets
        extra = 3 if n.wrist_feature else 0
        self.F = MLP(nq, POSE_DIM + K, n.f_width, n.f_layers, n.residual)
        self.I = MLP(POSE_DIM + extra + K, nq, n.i_width, n.i_layers, n.residual)
        self.D = BNAF(POSE_DIM + K, n.d_hidden_factor, n.d_layers, n.d_flows)
        f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
        self.register_buffer("q_mid", f32((np.asarray(upper) + np.asarray(lower)) / 2))
        self.register_buffer("q_half", f32((np.asarray(upper) - np.asarray(lower)) / 2))
        self.register_buffer("x_mean", f32(x_mean))
        self.register_buffer("x_std", f32(x_std))
        self.register_buffer("wrist_c", f32(np.zeros(3) if wrist is None else wrist))

    @property
    def latent_dim(self) -> int:
        return self.spec.latent_dim

    # -- normalisation --
    def norm_q(self, q: torch.Tensor) -> torch.Tensor:
        return (q - self.q_mid) / self.q_half

    def denorm_q(self, qn: torch.Tensor) -> torch.Tensor:
        return qn * self.q_half + self.q_mid

    def norm_x(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.x_mean) / self.x_std

    # -- maps --
    def forward_map(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """q (N,nq) rad -> (normalised x prediction (N,9), latent z (N,K))."""
        out = self.F(self.norm_q(q))
        return out[:, :POSE_DIM], out[:, POSE_DIM:]

    def inverse_norm(self, xn: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Normalised x (N,9), z (N,K) -> normalised q (N,nq)."""
        feats = [xn]
        if self.spec.nets.wrist_feature:
            x = xn * self.x_std + self.x_mean
            c1, c2 = x[:, COL1], x[:, COL2]
            c = self.wrist_c
            w = x[:, POS] + c[0] * c1 + c[1] * c2 + c[2] * torch.linalg.cross(c1, c2)
            feats.append((w - self.x_mean[:3]) / self.x_std[:3])
        out = self.I(torch.cat([*feats, z], dim=1))
        return torch.tanh(out) if self.spec.nets.bounded else out

    def infer(self, *inputs: torch.Tensor) -> torch.Tensor:
        """The protocol's inference (:mod:`pipeline.models.protocol`): :meth:`inverse` of
        checked poses x (N,9) and latents z (N,K)."""
        check_inputs(self, inputs)
        return self.inverse(*inputs)

    def inverse(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Raw x (N,9), z (N,K) -> q (N,nq) rad."""
        return self.denorm_q(self.inverse_norm(self.norm_x(x), z))

    # -- densities (raw x units) --
    def _log_jac(self) -> torch.Tensor:
        return torch.log(self.x_std).sum()

    def log_px(self, x: torch.Tensor) -> torch.Tensor:
        """log p(x) (N,) of raw poses x (N,9): the marginal of D's first nine conditionals."""
        xi = torch.cat(
            [self.norm_x(x), torch.zeros(x.shape[0], self.latent_dim, device=x.device)], 1
        )
        return self.D.log_prob(xi, dims=POSE_DIM) - self._log_jac()

    def log_pxz(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """log p(x, z) (N,) of raw x (N,9) and latents z (N,K)."""
        return self.D.log_prob(torch.cat([self.norm_x(x), z], 1)) - self._log_jac()


def to_blob(nets: ReachabilityNets) -> dict:
    """Plain data for ``model.pt``: the spec (flat) and the weights, on the CPU."""
    return {
        "spec": nets.spec.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in nets.state_dict().items()},
    }


def from_blob(blob: dict) -> ReachabilityNets:
    """Inverse of :func:`to_blob` (the limits and normalisation are buffers in the weights);
    a mismatch raises ``KeyError``/``TypeError``/``ValueError``/``RuntimeError``."""
    spec = NetSpec.from_dict(blob["spec"])
    nets = ReachabilityNets(spec, np.zeros(spec.nq), np.ones(spec.nq), np.zeros(9), np.ones(9))
    nets.load_state_dict(blob["state_dict"])
    return nets.eval()
