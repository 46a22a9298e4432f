"""Images to PNG: one image, or a titled grid of them; written atomically."""
from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

def _image_uint8(image, what: str = "image") -> np.ndarray:
    img = torch.as_tensor(image).detach().cpu()
    if img.dim() == 2:
        img = img[..., None].expand(-1, -1, 3)
    if img.dim() != 3 or img.shape[-1] not in (3, 4):
        raise ValueError(f"{what} must be (H, W, 3) (or (H, W) grey), got {tuple(img.shape)}")
    if img.dtype == torch.uint8:
        return img.numpy()
    img = img.to(torch.float64)
    if not torch.isfinite(img).all():
        raise ValueError(f"{what} contains NaN or inf values")
    return (img.clamp(0, 1) * 255 + 0.5).floor().to(torch.uint8).numpy()


def save_png(image, path) -> Path:
    """Write an ``(H, W, 3)`` float image in [0, 1] (row 0 at the top) as an 8-bit RGB PNG.

    ``(H, W)`` grey images and uint8 images are accepted too; values are clamped to [0, 1] and
    rounded to the nearest of the 256 levels. Parent folders are created. Returns the path.
    """
    from PIL import Image

    p = Path(os.fspath(path)).expanduser()
    arr = _image_uint8(image)
    _save_atomically(Image.fromarray(np.ascontiguousarray(arr), mode="RGBA" if arr.shape[-1] == 4 else "RGB"), p)
    return p


def _save_atomically(pil_image, p: Path) -> None:
    """Write a PIL image beside ``p`` and rename it into place: an interrupted save (Ctrl-C) leaves
    the earlier file, never half a PNG. Parent folders are created."""
    import tempfile

    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part", dir=p.parent)
    os.close(fd)
    try:
        pil_image.save(tmp, format="PNG")
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def save_image_grid(images, path, *, columns: int | None = None, titles: Sequence[str] | None = None,
                    pad: int = 4, background=(1.0, 1.0, 1.0)) -> Path:
    """Tile ``images`` (a sequence of ``(H, W, 3)`` images, sizes may differ) into one PNG.

    ``columns`` defaults to a near-square grid; ``titles`` (one per image) are drawn above the cells
    in PIL's built-in font; ``pad`` pixels of ``background`` separate the cells. Returns the path.
    """
    from PIL import Image, ImageDraw

    images = [_image_uint8(im, f"images[{i}]")[..., :3] for i, im in enumerate(images)]
    if not images:
        raise ValueError("images must hold at least one image")
    if titles is not None and len(titles) != len(images):
        raise ValueError(f"titles must have one entry per image ({len(images)}), got {len(titles)}")
    n = len(images)
    columns = int(columns) if columns else math.ceil(math.sqrt(n))
    if columns < 1:
        raise ValueError(f"columns must be a positive integer, got {columns}")
    rows = math.ceil(n / columns)
    cell_h = max(im.shape[0] for im in images)
    cell_w = max(im.shape[1] for im in images)
    title_h = 12 if titles is not None else 0
    bg = tuple(int(round(float(c) * 255)) for c in background)
    canvas = Image.new("RGB", (columns * (cell_w + pad) + pad, rows * (cell_h + title_h + pad) + pad), bg)
    draw = ImageDraw.Draw(canvas)
    for i, im in enumerate(images):
        r, c = divmod(i, columns)
        x = pad + c * (cell_w + pad)
        y = pad + r * (cell_h + title_h + pad)
        if titles is not None:
            fg = (0, 0, 0) if sum(bg) > 384 else (255, 255, 255)
            draw.text((x, y), str(titles[i])[: max(1, cell_w // 6)], fill=fg)
        canvas.paste(Image.fromarray(np.ascontiguousarray(im), mode="RGB"), (x, y + title_h))
    _save_atomically(canvas, Path(os.fspath(path)).expanduser())
    return Path(os.fspath(path)).expanduser()
