"""Splatting kernels and their precomputed footprint tables (lecture slides 46–48).

A splatting kernel is a spherically symmetric function ``k(ρ)`` of the distance ``ρ`` from a voxel
centre measured in *voxel index units* (one unit = one voxel spacing along each axis), with finite
support ``ρ <= radius``, normalized so that its integral over index space is 1 (one voxel's cell).

Its **footprint** is its integral along a line at distance ``r`` from the centre,

    F(r) = ∫ k(√(r² + t²)) dt,          ∫∫ F(|w|) d²w = 1,

the same for every direction (the kernel is spherical), so one 1-D radial table serves every view;
under an affine map of index space (anisotropic spacing, the local linearization of a perspective
projection) the footprint becomes ``F(√(qᵀ A q))`` on an ellipse (EWA splatting, Zwicker et al.
2001). For image-aligned sheets (Mueller & Crawfis 1998) a kernel is cut into slabs, so the table of
**footprint slices** ``C(r, ζ)`` holds the fraction of ``F(r)`` that lies before depth ``ζ`` along
the line.

Tables are built once per (kernel, radius, sigma, resolution, dtype, device) and kept in a
module-level cache (:func:`footprint_table`); they do not depend on the volume or the view.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

KERNELS = ("gaussian", "bspline", "tent")
# the support radius (voxel units) a kernel gets when none is given; the Gaussian's sigma default
DEFAULT_RADIUS = {"gaussian": 2.0, "bspline": 2.0, "tent": 1.5}
DEFAULT_SIGMA = 0.6


def kernel_profile(kernel: str, radius: float, sigma: float | None = None):
    """The unnormalized radial profile ``k(ρ)`` of ``kernel`` as a function of ``ρ (...)``.

    ``gaussian``: ``exp(-ρ²/(2σ²))`` truncated at ``radius``; ``bspline``: the cubic B-spline
    ``B3(2ρ/radius)`` (support radius ``radius``; 2 is the classic B-spline); ``tent``: ``1 - ρ/radius``.
    """
    if kernel == "gaussian":
        s2 = 2.0 * float(sigma) ** 2
        return lambda rho: torch.where(rho <= radius, torch.exp(-rho * rho / s2), torch.zeros_like(rho))
    if kernel == "bspline":
        return lambda rho: b3(2.0 * rho / radius)
    if kernel == "tent":
        return lambda rho: (1.0 - rho / radius).clamp_min(0)
    raise ValueError(f"kernel must be one of {', '.join(KERNELS)}; got {kernel!r}")


def b3(x: torch.Tensor) -> torch.Tensor:
    """The centred cubic B-spline ``B3(x)`` (support ``|x| < 2``, unit integral), same shape: the
    radial ``bspline`` kernel's profile (of ``2ρ/radius``) and the tensor-product splat's factor."""
    ax = x.abs()
    a, b = (2.0 - ax).clamp_min(0), (1.0 - ax).clamp_min(0)
    return (a * a * a - 4.0 * (b * b * b)) * (1.0 / 6.0)


@dataclass(eq=False)
class FootprintTable:
    """A kernel's footprint, tabulated.

    Attributes:
        kernel, radius, sigma, resolution: what it was built from (``radius`` in voxel units).
        profile: ``(resolution + 1,)`` ``F(r)`` at ``r_i = i·radius/resolution``, scaled so that the
            piecewise-linear interpolant integrates to exactly 1 over the plane.
        slices: ``(1, 1, 2·resolution + 1, resolution + 1)`` ``C(r, ζ)`` (rows: ``ζ`` evenly over
            ``[-radius, radius]``; columns: ``r``), the cumulative fraction of the footprint line
            integral before ``ζ``: 0 at ``ζ = -radius``, 1 at ``+radius`` (laid out for ``grid_sample``).
        variance: per-axis second moment of the footprint (= of the 3-D kernel), in voxel units².
        kernel_integral: ``∫ k d³u`` of the unnormalized profile (the normalization of ``k``).
        build_seconds: time the build took.
    """
    kernel: str
    radius: float
    sigma: float | None
    resolution: int
    profile: torch.Tensor
    slices: torch.Tensor
    variance: float
    kernel_integral: float = 1.0
    build_seconds: float = 0.0
    _slice_tables: dict = field(default_factory=dict, repr=False)

    # -- lookups ----------------------------------------------------------------------------------
    def __call__(self, r: torch.Tensor) -> torch.Tensor:
        """``F(r)`` by linear interpolation, 0 for ``r >= radius``. ``r (...)`` -> ``(...)``."""
        n = self.resolution
        prof = self.profile.to(dtype=r.dtype, device=r.device)
        pos = r * (n / self.radius)
        i0 = pos.floor().clamp(0, n - 1)
        frac = pos - i0
        i0 = i0.to(torch.int64)
        lo = prof.take(i0)
        hi = prof.take(i0 + 1)
        out = torch.lerp(lo, hi, frac)
        return torch.where(pos < n, out, torch.zeros_like(out))

    def from_squared(self, r2: torch.Tensor) -> torch.Tensor:
        """``F(√r2)`` for squared distances ``r2 (...)`` (linear interpolation in ``r``)."""
        return self(torch.sqrt(r2.clamp_min(0)))

    SQUARED_SAMPLES = 4096

    def squared_lookup(self, r2: torch.Tensor) -> torch.Tensor:
        """The fast path of :meth:`from_squared`: the table resampled (by its own linear
        interpolation in ``r``) on ``SQUARED_SAMPLES`` even steps of ``r²`` and read at the nearest
        step — one gather per value, within ``R²/8192`` in ``r²`` of the interpolated table."""
        key = ("squared", r2.dtype, r2.device)
        if key not in self._slice_tables:
            m = self.SQUARED_SAMPLES
            grid = torch.linspace(0.0, self.radius ** 2, m + 1, dtype=torch.float64)
            fine = self.from_squared(grid)
            fine[-1] = 0.0
            self._slice_tables[key] = torch.cat([fine, torch.zeros(1, dtype=torch.float64)]).to(
                dtype=r2.dtype, device=r2.device)
        fine = self._slice_tables[key]
        m = self.SQUARED_SAMPLES
        pos = (r2 * (m / self.radius ** 2)).round_().clamp_(0, m + 1)
        return fine.take(pos.to(torch.int64))

    def cumulative(self, r: torch.Tensor, zeta: torch.Tensor) -> torch.Tensor:
        """``C(r, ζ)``: the fraction of the line integral at distance ``r`` lying before ``ζ`` (both in
        voxel units, broadcast to a common shape ``(...)``); clamped to 0 / 1 outside the support."""
        r, zeta = torch.broadcast_tensors(r, zeta)
        key = (r.dtype, r.device)
        if key not in self._slice_tables:
            self._slice_tables[key] = self.slices.to(dtype=r.dtype, device=r.device)
        table = self._slice_tables[key]
        shape = r.shape
        grid = torch.empty(1, 1, r.numel(), 2, dtype=r.dtype, device=r.device)
        torch.mul(r.reshape(-1), 2.0 / self.radius, out=grid[0, 0, :, 0]).sub_(1.0)
        torch.mul(zeta.reshape(-1), 1.0 / self.radius, out=grid[0, 0, :, 1])
        out = F.grid_sample(table, grid, mode="bilinear", padding_mode="border", align_corners=True)
        return out.reshape(shape)

    def lattice(self, ndim: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
        """The reconstruction's weights at integer offsets within the support: for ``ndim = 3`` the
        normalized kernel ``k(|u|)``, for ``ndim = 2`` the footprint ``F(|w|)`` (what a sheet of
        voxels integrates to along a ray perpendicular to it). Offsets ``(P, ndim)`` int64, values
        ``(P,)`` float64 (they sum to ≈ 1: the partition of unity at a voxel)."""
        n = int(math.floor(self.radius))
        ax = torch.arange(-n, n + 1)
        off = torch.cartesian_prod(*([ax] * ndim)).reshape(-1, ndim)
        rho = torch.linalg.vector_norm(off.to(torch.float64), dim=1)
        if ndim == 3:
            val = kernel_profile(self.kernel, self.radius, self.sigma)(rho) / self.kernel_integral
        elif ndim == 2:
            val = self(rho)
        else:
            raise ValueError(f"ndim must be 2 or 3, got {ndim}")
        keep = val > 0
        return off[keep], val[keep]

    def integral(self) -> float:
        """``∫∫ F(|w|) d²w`` of the interpolated table (1 by construction)."""
        return float(_radial_moment(self.profile, self.radius, 1))

    def stamp(self, conic: torch.Tensor, half: tuple[int, int], *, normalize: bool = True) -> torch.Tensor:
        """The footprint ``F(√(dᵀ A d))`` sampled at integer pixel offsets ``d = (dx, dy)``,
        ``|dx| <= half[0]``, ``|dy| <= half[1]``: a ``(2·half[1] + 1, 2·half[0] + 1)`` image (rows dy).

        ``conic`` is ``A`` as ``(a, b, c)``: ``dᵀAd = a·dx² + 2b·dx·dy + c·dy²``. ``normalize``: scale
        to sum 1 (else to ``√det A``, the continuous normalization).
        """
        a, b, c = (float(v) for v in conic)
        dx = torch.arange(-half[0], half[0] + 1, dtype=torch.float64)
        dy = torch.arange(-half[1], half[1] + 1, dtype=torch.float64)
        yy, xx = torch.meshgrid(dy, dx, indexing="ij")
        img = self.from_squared(a * xx * xx + 2 * b * xx * yy + c * yy * yy)
        if normalize:
            s = img.sum()
            return img / s if s > 0 else img
        return img * math.sqrt(max(a * c - b * b, 0.0))


def _radial_moment(profile: torch.Tensor, radius: float, power: int) -> torch.Tensor:
    """``∫∫ |w|^(power-1) F(|w|) d²w`` for the piecewise-linear interpolant of ``profile``; power 1
    is the integral, power 3 twice the per-axis second moment. Exact for the interpolant."""
    n = profile.numel() - 1
    h = radius / n
    r0 = torch.arange(n, dtype=torch.float64) * h
    f0, f1 = profile[:-1].to(torch.float64), profile[1:].to(torch.float64)
    # ∫_0^1 (f0 (1-u) + f1 u) (r0 + u h)^p h du, by Gauss-Legendre (exact for these polynomials)
    nodes, weights = _gauss_legendre(6)
    u = nodes[:, None]
    f = f0[None] * (1 - u) + f1[None] * u
    rr = r0[None] + u * h
    return (2 * math.pi * h * (weights[:, None] * f * rr ** power).sum())


def _gauss_legendre(n: int):
    import numpy as np
    x, w = np.polynomial.legendre.leggauss(n)
    return torch.tensor((x + 1) / 2, dtype=torch.float64), torch.tensor(w / 2, dtype=torch.float64)


def build_table(kernel: str, radius: float, sigma: float | None, resolution: int,
                oversample: int = 4) -> FootprintTable:
    """Integrate ``kernel`` along lines into a :class:`FootprintTable` (float64, on the CPU).

    Every table radius ``r`` gets a line integral over its chord ``|t| <= √(radius² - r²)`` by the
    composite trapezoid rule on ``2·max(oversample·resolution, 256)`` intervals, and a cumulative integral
    resampled at the table's depths ``ζ``.
    """
    t0 = time.perf_counter()
    k = kernel_profile(kernel, radius, sigma)
    n = int(resolution)
    m = max(oversample * n, 256)
    r = torch.linspace(0.0, radius, n + 1, dtype=torch.float64)
    half = torch.sqrt((radius * radius - r * r).clamp_min(0))                   # (n+1,)
    u = torch.linspace(-1.0, 1.0, 2 * m + 1, dtype=torch.float64)               # chord parameter
    t = half[:, None] * u[None, :]                                               # (n+1, 2m+1)
    vals = k(torch.sqrt(r[:, None] ** 2 + t * t))
    dt = (half / m)[:, None]
    seg = 0.5 * (vals[:, 1:] + vals[:, :-1]) * dt                                # trapezoids
    cum = torch.cat([torch.zeros(n + 1, 1, dtype=torch.float64), seg.cumsum(1)], 1)
    line = cum[:, -1]                                                            # F(r), unnormalized
    profile = line.clone()
    profile[-1] = 0.0                                                            # zero chord at the rim
    scale = _radial_moment(profile, radius, 1)
    if not scale > 0:
        width = f", sigma={sigma:g}" if kernel == "gaussian" and sigma is not None else ""
        raise ValueError(f"kernel {kernel!r} with radius={radius}{width} has no support at table_resolution={n} "
                         f"(the kernel is narrower than the table's spacing)")
    profile = profile / scale
    variance = float(_radial_moment(profile, radius, 3) / 2)
    # footprint slices: fraction of each line integral before depth zeta (zeta in [-R, R])
    zeta = torch.linspace(-radius, radius, 2 * n + 1, dtype=torch.float64)
    ok = (line > 0) & (half > 0)
    c = cum / torch.where(ok, line, torch.ones_like(line))[:, None]               # (n+1, 2m+1)
    safe_half = torch.where(ok, half, torch.ones_like(half))[:, None]
    pos = ((zeta[None, :] + safe_half) / (2 * safe_half) * (2 * m)).clamp(0, 2 * m)  # (n+1, 2n+1)
    j0 = pos.floor().clamp(0, 2 * m - 1).to(torch.int64)
    w = pos - j0
    frac = c.gather(1, j0) * (1 - w) + c.gather(1, j0 + 1) * w
    step = (zeta >= 0).to(torch.float64)[None, :].expand_as(frac)                  # the rim: a step
    frac = torch.where(ok[:, None], frac, step).T                                   # (2n+1, n+1)
    slices = frac[None, None].contiguous()
    return FootprintTable(kernel, float(radius), None if sigma is None else float(sigma), n, profile,
                          slices, variance, float(scale), time.perf_counter() - t0)


def _dct1(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Unnormalized DCT-I along ``dim`` (the FFT of the whole-sample mirrored signal); its own
    inverse up to the factor ``2·(n - 1)``. A length-1 axis is returned as is."""
    n = x.shape[dim]
    if n == 1:
        return x
    mirrored = torch.cat([x, x.flip(dim).narrow(dim, 1, n - 2)], dim)
    return torch.fft.rfft(mirrored, dim=dim).real.narrow(dim, 0, n)


#: samples per piece of :func:`_dct1_` (its temporaries are a few times this many)
_DCT_CHUNK = 1 << 21


def _dct1_(x: torch.Tensor, dim: int) -> torch.Tensor:
    """:func:`_dct1` of a 3-D ``x`` in place, a slab of lines at a time (the slabs cut across
    another axis), so the mirrored copy and its spectrum never exceed a few slabs' memory. Each
    slab is transformed in float64 and stored back in ``x``'s dtype."""
    if x.shape[dim] == 1:
        return x
    across = max((d for d in range(x.dim()) if d != dim), key=lambda d: x.shape[d])
    per = max(1, _DCT_CHUNK * x.shape[across] // max(x.numel(), 1))
    for i in range(0, x.shape[across], per):
        piece = x.narrow(across, i, min(per, x.shape[across] - i))
        piece.copy_(_dct1(piece.to(torch.float64), dim))
    return x


def prefilter(data: torch.Tensor, table: FootprintTable, dims: tuple[int, ...] = (0, 1, 2), *,
              overwrite: bool = False) -> torch.Tensor:
    """Splat coefficients ``c (D, H, W)`` whose reconstruction interpolates ``data`` at the voxels
    (as B-spline prefiltering does for cubic B-splines), with whole-sample mirrored boundaries. The
    lattice weights are normalized to sum 1, so the coefficients keep the data's mean and the line
    integrals their mass; the reconstruction at the voxels is then exact up to the kernel's
    partition-of-unity ripple there (+0.7 % for the default Gaussian in 3-D, < 1e-4 in 2-D).

    ``dims = (0, 1, 2)``: the 3-D kernel reconstruction ``Σ_u c_u k(v - u) = data_v``. Two dims: the
    2-D footprint reconstruction within every slice across the remaining dim (what axis-aligned
    sheets reconstruct, the footprint sampled at in-slice offsets). Solved exactly in the DCT-I
    basis, which diagonalizes the mirrored convolution with the lattice weights
    (:meth:`FootprintTable.lattice`): one transform per axis, a division, and back.

    ``overwrite``: ``data`` may be transformed in place where it is in the working dtype (a
    temporary the caller drops: no second copy of a large volume); the result is then ``data``.
    """
    dims = tuple(sorted(dims))
    off, val = table.lattice(len(dims))
    val = val / val.sum()          # DC gain 1: the coefficients keep the data's mean (and mass)
    # one working copy, transformed in place slab by slab in float64 (the slabs' temporaries are
    # bounded): float64 up to FLOAT64_PREFILTER_SAMPLES, above that in the data's dtype (at least
    # float32), so the frame's extra memory is one volume of the data's size (:func:`_work_dtype`)
    x = data if overwrite and data.dtype == _work_dtype(data) else data.to(_work_dtype(data), copy=True)
    shape = x.shape
    for d in dims:
        _dct1_(x, d)
    reach = int(off.abs().max()) if off.numel() else 0
    u = torch.arange(-reach, reach + 1, dtype=torch.float64, device=x.device)
    cosines = []
    for d in dims:
        n = shape[d]
        k = torch.arange(n, dtype=torch.float64, device=x.device)
        c = torch.cos(math.pi * k[:, None] * u[None, :] / (n - 1)) if n > 1 else \
            torch.ones(1, u.numel(), dtype=torch.float64, device=x.device)
        view = [1, 1, 1, u.numel()]
        view[d] = n
        cosines.append(c.reshape(view))
    # eigenvalues: the lattice weights' cosine transform at every DCT-I frequency (a few dozen taps)
    lam = torch.zeros([shape[d] if d in dims else 1 for d in range(3)], dtype=torch.float64, device=x.device)
    for o, v in zip(off.tolist(), val.tolist()):
        term = torch.full((), v, dtype=torch.float64, device=x.device)
        for c, oi in zip(cosines, o):
            term = term * c[..., oi + reach]
        lam += term
    scale = 1.0
    for d in dims:
        scale *= 2 * (shape[d] - 1) if shape[d] > 1 else 1
    lam.mul_(scale)            # the inverse transform's factor folded into the division
    _div_slabs_(x, lam)
    for d in dims:
        _dct1_(x, d)
    return x.to(data.dtype)


#: volumes up to this many samples are prefiltered in a float64 working copy (at most 128 MiB);
#: larger ones store the partial transforms in the data's dtype (at least float32): each rounds to
#: 6e-8 of its size, a relative error far below what an image resolves — but an exactly zero
#: region of the data (a plateau's gradient) comes back as noise of that relative size instead of
#: zeros of 1e-17, which a shading normal taken from it can tell
FLOAT64_PREFILTER_SAMPLES = 1 << 24


def _work_dtype(data: torch.Tensor) -> torch.dtype:
    if data.numel() <= FLOAT64_PREFILTER_SAMPLES:
        return torch.float64
    return torch.promote_types(data.dtype, torch.float32)


def _div_slabs_(x: torch.Tensor, lam: torch.Tensor) -> None:
    """``x /= lam`` in place (``lam`` broadcast to ``x (D, H, W)``), computed in float64 a slab of
    slices at a time so that no float64 copy of ``x`` is made."""
    per = max(1, _DCT_CHUNK // max(x[0].numel(), 1))
    for i in range(0, x.shape[0], per):
        j = min(i + per, x.shape[0])
        piece = x[i:j]
        den = lam[i:j] if lam.shape[0] > 1 else lam
        piece.copy_(piece.to(torch.float64) / den)


_TABLES: dict = {}


def _table_key(kernel: str, radius: float, sigma: float | None, resolution: int) -> tuple:
    return (kernel, float(radius), None if kernel != "gaussian" else float(sigma), int(resolution))


def table_is_cached(kernel: str, radius: float, sigma: float | None, resolution: int) -> bool:
    """Whether :func:`footprint_table` has these parameters' table already (a frame reusing it
    reports no precompute time)."""
    return _table_key(kernel, radius, sigma, resolution) in _TABLES


def footprint_table(kernel: str, radius: float, sigma: float | None, resolution: int) -> tuple[FootprintTable, bool]:
    """The cached :class:`FootprintTable` for these parameters and whether it was built just now."""
    key = _table_key(kernel, radius, sigma, resolution)
    if key in _TABLES:
        return _TABLES[key], False
    table = build_table(kernel, radius, sigma if kernel == "gaussian" else None, resolution)
    _TABLES[key] = table
    return table, True


def clear_cache() -> None:
    """Forget every cached table (the next frame rebuilds them)."""
    _TABLES.clear()
