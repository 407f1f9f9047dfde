import torch

from pipeline.models.losses import mmd, pose_error


def test_mmd_zero_for_same_distribution_and_grows_with_shift():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(400, 3, generator=g), torch.randn(400, 3, generator=g)
    same = float(mmd(a, b))
    assert abs(same) < 5e-3
    shifts = [float(mmd(a, b + s)) for s in (0.25, 0.5, 1.0, 2.0)]
    assert shifts[0] > 5 * abs(same) and shifts == sorted(shifts)


def test_pose_error_weights_rotation():
    x = torch.zeros(2, 9)
    y = x.clone()
    y[0, 0] = 0.1  # 10 cm
    y[1, 3] = 1.0  # rotation column off by 1
    e = pose_error(y, x, rot_weight=0.1)
    assert torch.allclose(e, torch.tensor([0.01, 0.01]))
