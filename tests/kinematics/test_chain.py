import numpy as np
import torch

from pipeline.kinematics.chain import rotation_log
from pipeline.kinematics.pose import quat_to_matrix


def test_rotation_log_gradient_is_finite_at_identity_and_matches_fd():
    R = torch.eye(3, dtype=torch.float64)[None].repeat(1, 1, 1).requires_grad_(True)
    w = rotation_log(R)
    (w * torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64)).sum().backward()
    assert torch.isfinite(R.grad).all()
    # d w / d R at the identity: w = vee(R - R^T) / 2, so dw_x/dR21 = 0.5, dw_x/dR12 = -0.5
    assert abs(float(R.grad[0, 2, 1]) - 0.5) < 1e-9 and abs(float(R.grad[0, 1, 2]) + 0.5) < 1e-9


def test_rotation_log_values_and_gradients_away_from_identity():
    rng = np.random.default_rng(0)
    q = rng.standard_normal((20, 4))
    R = torch.as_tensor(quat_to_matrix(q), dtype=torch.float64)
    w = rotation_log(R)
    ang = w.norm(dim=1)
    # exp(w) reproduces R (Rodrigues)
    k = w / ang[:, None]
    K = torch.zeros(20, 3, 3, dtype=torch.float64)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(1, 2)
    s, c = torch.sin(ang)[:, None, None], torch.cos(ang)[:, None, None]
    Rr = torch.eye(3, dtype=torch.float64) + s * K + (1 - c) * K @ K
    assert torch.allclose(Rr, R, atol=1e-9)
    Rg = R[:3].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda r: rotation_log(r), (Rg,), eps=1e-6, atol=1e-5)
