"""Footprint geometry (EWA, Zwicker et al. 2001): each voxel's screen covariance and the conic of
its footprint."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ...footprint import FootprintTable


@dataclass
class Geometry:
    """Per-voxel screen geometry of the footprints, float64; orthographic fields are shared by all
    voxels and stored once (leading dimension 1).

    ``q (N, 2)``: projected centre (column, row); ``z (N,)``: camera depth; ``cov (N, 2, 2)``: ``Σ``,
    the footprint's shape in pixels² per voxel unit² (points at index distance ``r`` from the line
    through the centre lie on ``δqᵀΣ⁻¹δq = r²``); ``shear (N, 2)``: camera depth of a footprint line's
    midpoint per pixel offset; ``depth_scale (N,)``: voxel units per unit of camera depth along a
    ray; ``depth_extent (N,)``: camera-depth half-extent of the kernel per voxel unit of radius;
    ``mass (N,)``: the cell's ray-space volume ``|det M|·det S / cos θ`` (pixels² × world length).
    ``q`` and ``z`` may be :class:`LazyRows` (computed per batch of voxels, orthographic cameras).
    """
    q: torch.Tensor
    z: torch.Tensor
    cov: torch.Tensor
    shear: torch.Tensor
    depth_scale: torch.Tensor
    depth_extent: torch.Tensor
    mass: torch.Tensor

    def rows(self, name: str, idx):
        t = getattr(self, name)
        return t if t.shape[0] == 1 and name not in ("q", "z") else t[idx]


class LazyRows:
    """Per-voxel rows ``(N, ...)`` computed for the voxels asked for, not stored: ``rows[idx]`` or
    ``rows.index_select(0, idx)`` with ``idx (n,)`` a tensor of voxel indices -> ``(n, ...)``.
    An orthographic camera's centres ``q`` and depths ``z`` are affine in the lattice index, cheap
    to recompute per batch of voxels, and 24 bytes a voxel to keep for a whole voxel set."""

    def __init__(self, shape: tuple, rows):
        self.shape, self._rows = tuple(shape), rows

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, idx: torch.Tensor) -> torch.Tensor:
        return self._rows(idx)

    def index_select(self, dim: int, idx: torch.Tensor) -> torch.Tensor:
        if dim != 0:
            raise ValueError(f"LazyRows.index_select: dim must be 0, got {dim}")
        return self._rows(idx)


def _ray_space(camera, world: torch.Tensor):
    """Ray space (pixel column, pixel row, camera depth) at world points ``world (N, 3)``: projected
    centres ``q (N, 2)``, camera depths ``z (N,)``, the Jacobian ``(N, 3, 3)`` (``(1, 3, 3)`` for
    orthographic cameras, where it is constant) of the map from world to ray space — for
    perspective its local affine approximation — and ``cos θ`` of the ray to the voxel against the
    view axis ``(N,)`` (``(1,)``)."""
    dev = world.device
    view = camera.view_matrix(torch.float64, dev)
    rot = view[:3, :3]
    cam = world @ rot.T + view[:3, 3]
    f = camera.height / (2 * camera.half_height)
    cx, cy = (camera.width - 1) / 2, (camera.height - 1) / 2
    x, y, z = cam.unbind(-1)
    if camera.orthographic:
        q = torch.stack([f * x + cx, -f * y + cy], -1)
        jac = torch.diag(torch.tensor([f, -f, 1.0], dtype=torch.float64, device=dev))[None]
        cos = torch.ones(1, dtype=torch.float64, device=dev)
    else:
        zs = z.clamp_min(1e-12)
        q = torch.stack([f * x / zs + cx, -f * y / zs + cy], -1)
        jac = torch.zeros(len(world), 3, 3, dtype=torch.float64, device=dev)
        jac[:, 0, 0] = f / zs
        jac[:, 0, 2] = -f * x / zs ** 2
        jac[:, 1, 1] = -f / zs
        jac[:, 1, 2] = f * y / zs ** 2
        jac[:, 2, 2] = 1.0
        cos = zs / torch.linalg.vector_norm(cam, dim=-1).clamp_min(1e-12)
    return q, z, jac @ rot, cos


class LatticeProjection:
    """An orthographic camera's map from lattice indices ``(i, j, k) = (z, y, x)`` to ray space
    (pixel column, pixel row, camera depth): affine in the index, so the grid's axes are projected
    once per frame and each voxel's point is ``shift + i·a_i + j·a_j + k·a_k`` (the same map as world
    positions, the camera transform and the pixel map one after another, rounded differently:
    about 1e-16 relative). float64."""

    def __init__(self, camera, origin, spacing):
        view = camera.view_matrix(torch.float64)
        f = camera.height / (2 * camera.half_height)
        pix = torch.diag(torch.tensor([f, -f, 1.0], dtype=torch.float64))
        rot = pix @ view[:3, :3]                                   # world -> (column, row, depth)
        sp = torch.tensor(spacing, dtype=torch.float64)
        centre = torch.tensor([(camera.width - 1) / 2, (camera.height - 1) / 2, 0.0], dtype=torch.float64)
        shift = rot @ torch.tensor(origin, dtype=torch.float64) + pix @ view[:3, 3] + centre
        self.axes = (rot * sp).T.flip(0).tolist()                  # [index axis][ray-space column]
        self.shift = shift.tolist()

    def columns(self, ijk: torch.Tensor, cols) -> torch.Tensor:
        """Ray-space columns ``cols`` (0 column, 1 row, 2 depth) of voxels at ``ijk (N, 3)`` ->
        ``(N, len(cols))`` float64."""
        idx = [ijk[:, a].to(torch.float64) for a in range(3)]
        out = torch.empty(ijk.shape[0], len(cols), dtype=torch.float64, device=ijk.device)
        for o, c in enumerate(cols):
            col = out[:, o]
            torch.mul(idx[0], self.axes[0][c], out=col)
            col.add_(idx[1], alpha=self.axes[1][c]).add_(idx[2], alpha=self.axes[2][c]).add_(self.shift[c])
        return out

    def centres(self, ijk: torch.Tensor) -> torch.Tensor:
        """Projected centres ``q (N, 2)`` (column, row) of voxels at ``ijk (N, 3)``."""
        return self.columns(ijk, (0, 1))

    def depths(self, ijk: torch.Tensor) -> torch.Tensor:
        """Camera depths ``z (N,)`` of voxels at ``ijk (N, 3)``."""
        return self.columns(ijk, (2,))[:, 0]


def project_footprints(camera, spacing, world: torch.Tensor) -> Geometry:
    """The EWA geometry of voxel kernels at world points ``world (N, 3)`` (float64) for ``camera``.

    ``spacing`` ``(sx, sy, sz)`` scales the unit kernel. Ray space is (pixel column, pixel row,
    camera depth); its Jacobian ``M`` (with the camera axes, constant for orthographic cameras) maps
    the kernel's world covariance ``S²`` to ``P = M S² Mᵀ``, whose blocks give the rest.
    """
    q, z, jac, cos = _ray_space(camera, world)
    s2 = torch.tensor(spacing, dtype=torch.float64, device=world.device) ** 2
    p = (jac * s2) @ jac.transpose(1, 2)                 # (N, 3, 3) = B Bᵀ
    cov = p[:, :2, :2]
    det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] ** 2
    inv = torch.stack([torch.stack([cov[:, 1, 1], -cov[:, 0, 1]], -1),
                       torch.stack([-cov[:, 0, 1], cov[:, 0, 0]], -1)], -2) / det[:, None, None]
    pz = p[:, :2, 2]
    shear = (inv @ pz[:, :, None])[:, :, 0]
    schur = (p[:, 2, 2] - (pz * shear).sum(-1)).clamp_min(1e-300)
    mass = torch.sqrt(det * schur) / cos
    return Geometry(q, z, cov, shear, 1.0 / torch.sqrt(schur), torch.sqrt(p[:, 2, 2]), mass)


def project_slice_footprints(camera, spacing, world: torch.Tensor, axis: int) -> Geometry:
    """The geometry of in-slice footprints for axis-aligned sheets of values (slices normal to world
    axis ``axis``): a voxel's 2-D footprint ``F(|δ|)`` over the in-slice index offset ``δ`` from it,
    carried to the screen by the (local affine) map ``A (N, 2, 2)`` from the slice plane to pixels.
    The pixel ``q``'s ray crosses the slice at ``δ = A⁻¹(q - q_v)``, so a sheet of these footprints
    holds the slice's 2-D reconstruction (what the in-slice prefilter inverts) where each ray
    crosses it, for any view direction: ``Σ = A Aᵀ``, ``mass = |det A|`` (the footprint's area in
    pixels², its integral being 1 over the slice). Depth fields are those of the 3-D kernel
    (:func:`project_footprints`); such sheets are never cut in depth."""
    line = project_footprints(camera, spacing, world)
    _, _, jac, _ = _ray_space(camera, world)
    plane = [a for a in range(3) if a != axis]
    sp = torch.tensor(spacing, dtype=torch.float64, device=world.device)
    a = jac[:, :2, plane] * sp[plane]                              # (N, 2, 2) pixels per index unit
    cov = a @ a.transpose(1, 2)
    mass = (a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]).abs()
    return Geometry(line.q, line.z, cov, torch.zeros_like(line.shear), torch.ones_like(line.depth_scale),
                    line.depth_extent, mass)


def screen_conic(cov: torch.Tensor, table: FootprintTable, floor: float, shift: float = 0.0):
    """The footprint ellipse with the EWA low-pass: its screen covariance ``σ_k²Σ`` (plus ``shift``
    px² on both axes) with every principal variance below ``floor`` px² raised to ``floor`` — the
    footprint convolved with a pixel-sized Gaussian where it is smaller than a pixel, left as it
    is where it is larger (the approximate EWA filter of Botsch et al. 2005: a full convolution
    would also blur every magnified footprint, against what the prefilter restores).

    Returns the conic ``(a, b, c)`` of ``A' = σ_k² Σ'⁻¹`` (the filtered footprint is
    ``F(√(δqᵀA'δq))``, ``δqᵀA'δq = a·dx² + 2b·dx·dy + c·dy²``), the support's bounding half-widths
    ``(hx, hy)`` in pixels and ``√det A'`` (the footprint's continuous normalization), each ``(N,)``.
    """
    var = table.variance
    s00, s11, s01 = var * cov[:, 0, 0] + shift, var * cov[:, 1, 1] + shift, var * cov[:, 0, 1]
    if floor > 0:
        # Σ' = max(λ1, v)·P1 + max(λ2, v)·P2 over the eigenprojections P1 + P2 = I of Σ
        half_tr, half_gap = (s00 + s11) / 2, torch.sqrt(((s00 - s11) / 2) ** 2 + s01 ** 2)
        l1, l2 = half_tr + half_gap, half_tr - half_gap
        split = half_gap > 1e-12 * half_tr.clamp_min(1e-300)
        gap = torch.where(split, 2 * half_gap, torch.ones_like(half_gap))
        p00 = torch.where(split, (l1 - s00) / gap, torch.full_like(gap, 0.5))     # P2 = (λ1·I - Σ)/(λ1 - λ2)
        p11 = torch.where(split, (l1 - s11) / gap, torch.full_like(gap, 0.5))
        p01 = torch.where(split, -s01 / gap, torch.zeros_like(gap))
        m1, m2 = l1.clamp_min(floor), l2.clamp_min(floor)
        s00, s11, s01 = m1 * (1 - p00) + m2 * p00, m1 * (1 - p11) + m2 * p11, (m2 - m1) * p01
    det = s00 * s11 - s01 * s01
    a, b, c = var * s11 / det, -var * s01 / det, var * s00 / det
    rad = table.radius / math.sqrt(var)
    return (a, b, c), (rad * torch.sqrt(s00), rad * torch.sqrt(s11)), var / torch.sqrt(det)


# -- the frame --------------------------------------------------------------------------------------
