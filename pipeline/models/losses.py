"""Training losses: MMD between sample sets (paper ref [22], Ardizzone et al. 2019) and
pose errors through the exact kinematics."""

from __future__ import annotations

import torch

from pipeline.kinematics.pose import POS

IMQ_SCALES = (0.05, 0.2, 0.9)  # Ardizzone et al.'s inverse multiquadric widths (squared h)


def mmd(a: torch.Tensor, b: torch.Tensor, scales: tuple[float, ...] = IMQ_SCALES) -> torch.Tensor:
    """Unbiased squared MMD between samples a (N,d) and b (M,d).

    Kernel: a sum of inverse multiquadrics k(u, v) = h / (h + |u - v|^2) over ``scales``
    (h in squared units of the normalised data); heavy tails keep gradients alive for
    far-apart sets. ~0 for samples of one distribution, grows with a shift.
    """

    def k(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        d2 = torch.cdist(u, v).pow(2)
        return sum(h / (h + d2) for h in scales)

    n, m = a.shape[0], b.shape[0]
    kaa, kbb, kab = k(a, a), k(b, b), k(a, b)
    saa = (kaa.sum() - kaa.diagonal().sum()) / (n * (n - 1))
    sbb = (kbb.sum() - kbb.diagonal().sum()) / (m * (m - 1))
    return saa + sbb - 2 * kab.mean()


def pose_error(x_pred: torch.Tensor, x_true: torch.Tensor, rot_weight: float = 0.1) -> torch.Tensor:
    """Per-sample squared pose error (N,): |dp|^2 (m^2) + rot_weight^2 * |dR cols|^2.

    ``rot_weight`` (m) converts rotation-column error into metres: 0.1 means a 0.1 rad
    rotation error counts like 1 cm of position error.
    """
    dp = (x_pred[:, POS] - x_true[:, POS]).pow(2).sum(1)
    dr = (x_pred[:, POS.stop :] - x_true[:, POS.stop :]).pow(2).sum(1)
    return dp + rot_weight**2 * dr
