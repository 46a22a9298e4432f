import pytest
import torch
from skimage.metrics import structural_similarity

from toolkit import metrics


def test_ssim_matches_scikit_image():
    g = torch.Generator().manual_seed(0)
    a = torch.rand(48, 40, 3, generator=g)
    b = (a + 0.1 * torch.randn(48, 40, 3, generator=g)).clamp(0, 1)
    ours = metrics.ssim(a, b)
    theirs = structural_similarity(a.numpy(), b.numpy(), gaussian_weights=True, sigma=1.5,
                                   use_sample_covariance=False, data_range=1, channel_axis=-1)
    assert ours == pytest.approx(theirs, abs=1e-4)
    assert metrics.ssim(a, a) == pytest.approx(1.0)


def test_psnr():
    a = torch.zeros(8, 8, 3)
    assert metrics.psnr(a, a + 0.1) == pytest.approx(20.0)
    assert metrics.psnr(a, a) == float("inf")
    with pytest.raises(ValueError, match="shape"):
        metrics.psnr(a, torch.zeros(8, 9, 3))
