"""The model specs: each trained model's architecture and fit settings, one section of
the config each (``train.nets``, ``train.loss``, ``train.feasibility``, ``train.flow``).

A spec is both a config section (validated with the rest by :func:`pipeline.config.validate`)
and what ``model.pt`` stores of its model (:func:`pipeline.models.protocol.spec_from_dict`),
so a crafted file meets the same checks. Torch-free: composing a config loads no model code.
"""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.checks import MAX_LAYERS, MAX_WIDTH, require, within_limits


@dataclass(frozen=True)
class NetsConfig:
    f_width: int  # forward net F: q -> (x, z) (paper: 500)
    f_layers: int  # (paper: 6)
    i_width: int  # inverse net I: (x, z) -> q (paper: 500)
    i_layers: int  # (paper: 9)
    residual: bool  # skip connections + LayerNorm (ours) vs the paper's plain MLP
    bounded: bool  # squash I's output into the joint limits (tanh)
    d_hidden_factor: int  # B-NAF hidden size per dimension (paper: 66 = 6 x 11)
    d_layers: int
    d_flows: int  # B-NAF flows stacked in the same autoregressive order
    wrist_feature: bool  # feed I the wrist point p + R c, derived from the chain

    def __post_init__(self) -> None:
        for k in ("f_width", "i_width", "d_hidden_factor", "d_flows"):
            require(getattr(self, k) >= 1, f"train.nets.{k} must be >= 1")
        for k in ("f_layers", "i_layers", "d_layers"):
            require(getattr(self, k) >= 2, f"train.nets.{k} must be >= 2")
        within_limits(
            "train.nets",
            self,
            f_width=MAX_WIDTH,
            i_width=MAX_WIDTH,
            d_hidden_factor=512,
            d_flows=16,
            f_layers=MAX_LAYERS,
            i_layers=MAX_LAYERS,
            d_layers=MAX_LAYERS,
        )


@dataclass(frozen=True)
class LossConfig:
    q: float  # L_q: MSE(q, I(x, z_hat)), normalised joints
    c: float  # L_c: MSE([x, z_hat], F(I(x, z_hat))) (paper recipe: 1.0)
    z: float  # L_z: MMD([x, z_hat], [x, z ~ N(0, I)])
    fwd: float  # forward fit MSE(F(q)_x, x), normalised x
    fk: float  # exact-FK pose error of I(x, z_hat) (m^2), beyond the paper (paper: 0)
    fk_random: float  # exact-FK pose error of I(x, z) for z ~ N(0, I) (25% z = 0)
    rot_weight: float  # m per unit rotation-column error in the FK losses
    mmd_samples: int  # rows of the batch used for the MMD

    def __post_init__(self) -> None:
        for k in ("q", "c", "z", "fwd", "fk", "fk_random", "rot_weight"):
            require(getattr(self, k) >= 0, f"train.loss.{k} must be >= 0")
        require(self.mmd_samples >= 2, "train.loss.mmd_samples must be >= 2")


@dataclass(frozen=True)
class FeasibilityConfig:
    """The feasibility classifier trained on IK-labelled poses (``paths.labels``)."""

    enabled: bool  # false: feasible() is the paper's density rule log p(x) >= rho_x
    members: int  # ensemble members
    width: int
    layers: int  # linear layers per member
    steps: int
    batch: int
    lr: float
    min_tpr: float  # the threshold keeps this recall on held-out labels (and babbled poses)
    calib_fraction: float  # labels held out to set the threshold
    babbled_poses: int  # babbled poses (feasible by construction) the recall holds on too; 0: none
    max_false_yes: float  # yes answers scoring where more than this share of held-out yes
    # answers is wrong are verified by solve() in feasible() (1: never)

    def __post_init__(self) -> None:
        require(self.members >= 1 and self.width >= 1, "train.feasibility: members, width >= 1")
        require(self.layers >= 2, "train.feasibility.layers must be >= 2")
        require(self.steps >= 1 and self.batch >= 2, "train.feasibility: steps >= 1, batch >= 2")
        require(self.lr > 0, "train.feasibility.lr must be > 0")
        require(0 < self.min_tpr < 1, "train.feasibility.min_tpr must be in (0, 1)")
        require(0 < self.calib_fraction < 1, "train.feasibility.calib_fraction must be in (0, 1)")
        require(self.babbled_poses >= 0, "train.feasibility.babbled_poses must be >= 0")
        require(0 <= self.max_false_yes <= 1, "train.feasibility.max_false_yes must be in [0, 1]")
        within_limits("train.feasibility", self, members=64, width=MAX_WIDTH, layers=MAX_LAYERS)


@dataclass(frozen=True)
class FlowConfig:
    """The conditional normalizing flow p(q | x) behind ``sample_inverse`` and ``solve``
    (:mod:`pipeline.models.flow`), trained on the babbled (q, x) pairs."""

    enabled: bool  # false: solve() draws candidates from I(x, z) (the paper's nets)
    layers: int  # affine couplings
    width: int  # hidden width of each coupling's MLP
    depth: int  # linear layers per coupling MLP
    noise_max: float  # SoftFlow: largest training noise scale (units of u)
    equivariant: bool  # q1 relative to the wrist azimuth (when joint 1 turns about z)
    steps: int
    batch: int
    lr: float  # Adam, cosine decay to 2%

    def __post_init__(self) -> None:
        require(self.layers >= 1 and self.width >= 1, "train.flow: layers, width >= 1")
        require(self.depth >= 2, "train.flow.depth must be >= 2")
        require(self.noise_max >= 0, "train.flow.noise_max must be >= 0")
        require(self.steps >= 1 and self.batch >= 2, "train.flow: steps >= 1, batch >= 2")
        require(self.lr > 0, "train.flow.lr must be > 0")
        within_limits("train.flow", self, layers=MAX_LAYERS, width=MAX_WIDTH, depth=MAX_LAYERS)
