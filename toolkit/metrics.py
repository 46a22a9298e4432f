"""Image quality: SSIM (kornia, Wang et al. 2004 settings), PSNR, error maps."""
from __future__ import annotations

import math

import torch


def _check_pair(a, b, name="a, b"):
    a = torch.as_tensor(a)
    b = torch.as_tensor(b)
    if a.shape != b.shape:
        raise ValueError(f"images must have the same shape, got {tuple(a.shape)} and {tuple(b.shape)}")
    if a.dim() != 3 or a.shape[-1] != 3:
        raise ValueError(f"images must be (H, W, 3), got {tuple(a.shape)}")
    return a.to(torch.float64), b.to(torch.float64)


def ssim(a, b) -> float:
    """Mean SSIM of two ``(H, W, 3)`` images in [0, 1].

    Wang's settings: 11×11 Gaussian window, σ = 1.5, K1 = 0.01, K2 = 0.03, data range 1, valid
    padding, no epsilon; kornia gives the map, the score is its mean over pixels and channels.
    Images smaller than the window are compared with a window that fits (odd, at least 3 wide).
    """
    import kornia

    a, b = _check_pair(a, b)
    h, w = a.shape[:2]
    win = 11 if min(h, w) >= 11 else max(1, (min(h, w) - 1) // 2 * 2 + 1)
    x = a.permute(2, 0, 1)[None]
    y = b.permute(2, 0, 1)[None]
    m = kornia.metrics.ssim(x, y, win, max_val=1.0, eps=0.0, padding="valid")
    return float(m.mean())


def psnr(a, b) -> float:
    """Peak signal-to-noise ratio in dB of two ``(H, W, 3)`` images with data range 1 (inf if equal)."""
    a, b = _check_pair(a, b)
    mse = float(((a - b) ** 2).mean())
    return math.inf if mse == 0 else 10 * math.log10(1.0 / mse)


def error_map(a, b) -> torch.Tensor:
    """Per-pixel maximum absolute channel difference, ``(H, W)``."""
    a, b = _check_pair(a, b)
    return (a - b).abs().amax(-1).to(torch.float32)


def max_abs_diff(a, b) -> float:
    a, b = _check_pair(a, b)
    return float((a - b).abs().max())


def mean_abs_diff(a, b) -> float:
    a, b = _check_pair(a, b)
    return float((a - b).abs().mean())
