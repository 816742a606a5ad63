"""Batched photoelastic inverse solver (numba): Levenberg–Marquardt per disk.

Each disk's residual vector is the masked image minus the model of
:func:`granlab.core.kernels.photoelastic.grid_model` (offset + scale * fringe), plus
three weighted rows of force and torque balance; the Jacobian is analytic. The LM
iterations run on the Cartesian force components, in which the stress is linear
(:mod:`granlab.plugins.forces.linear_lm`, geometry from
:func:`granlab.core.kernels.photoelastic.flamant_geometry`). Disks
are solved in one compiled call over a packed batch (no Python per disk); frames run
in parallel through the pipeline's executors. With ``SolverSettings.blur_px > 0`` every
polished start ends with a Levenberg–Marquardt pass on the blurred model
(:func:`granlab.plugins.forces.linear_lm.lm_blurred`), the optics blur of
:func:`granlab.core.kernels.photoelastic.disk_model`.

Modules: this one packs the batch and loops over its disks;
:mod:`granlab.plugins.forces.disk_solve` is the per-disk driver (starts, restarts, the
blurred final pass, the cheap multi-start design of
:mod:`granlab.plugins.forces.multistart`); :mod:`granlab.plugins.forces.scans` holds the
guesses, costs, per-contact scans and the geometry-matched G^2 total it uses; with the
optics blur, :mod:`granlab.plugins.forces.blur_rescue` is a second pass over the solved
batch for the disks that all starts missed (the blurred-ranked multi-start design).

Units inside: pixels and the reduced force ``ft = f / (f_sigma * pixel_size)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from granlab.plugins.forces.blur_rescue import rescue_batch
from granlab.plugins.forces.disk_solve import disk_view, solve_disk
from granlab.plugins.forces.linear_lm import gauss_taps
from granlab.plugins.forces.scans import intensity_guess

# no multi-start for a disk whose fringe contrast is below this fraction of the batch median
_MULTI_MIN_CONTRAST = 0.25
MULTISTART_DEFAULT = 128


@dataclass
class DiskBatch:
    """Disks packed for the compiled solver.

    Attributes
    ----------
    offsets : (n + 1,) int64, pixel ranges of each disk in ``xs``, ``ys``, ``data``.
    xs, ys : (P,) float64, pixel positions relative to the disk centre, px, cell axes
        (y up).
    data : (P,) float64, measured fringe intensity of the pixels.
    radius_px : (n,) float64.
    ncontact : (n,) int64, contacts of each disk (<= kmax).
    beta : (n, kmax) float64, rim angles, rad.
    ft0 : (n, kmax) float64, initial reduced forces (<= 0: unknown, the solver scans).
    alpha0 : (n, kmax) float64, initial angles, rad.
    warm : (n,) bool or None, disks whose (ft0, alpha0) is a previous solution (e.g. the
        same tracked disk in the previous frame): the solver starts Levenberg–Marquardt
        from it directly and falls back to the scans only if that fit is poor.
    frow, fcol : (P,) int64, grid row and column of each fitted pixel on the disk's
        bounding-box grid (:func:`disk_pixel_grid` layout, side ``ngrid``).
    eoffsets, exs, eys, erow, ecol : the "eval" pixels of each disk (every pixel inside
        the disk, px, cell axes, and their grid row/column): where the fringe is evaluated
        before the optics blur (``SolverSettings.blur_px > 0``).
    ngrid : (n,) int64, side of each disk's bounding-box grid.
    intensity : (n, 2) float64 or None, intensity scale and offset of each disk's model
        ``offset + scale * fringe`` (from the frame, see
        :func:`granlab.plugins.forces.intensity.frame_intensity`); the fit keeps the scale
        within x0.8-1.25 of it when ``SolverSettings.fit_intensity`` is on. None, or a
        scale <= 0, estimates them from the disk's own pixels (98th - 2nd percentile),
        which is right only for a disk that shows at least one full fringe.
    """

    offsets: np.ndarray
    xs: np.ndarray
    ys: np.ndarray
    data: np.ndarray
    radius_px: np.ndarray
    ncontact: np.ndarray
    beta: np.ndarray
    ft0: np.ndarray
    alpha0: np.ndarray
    warm: np.ndarray | None = None
    frow: np.ndarray | None = None
    fcol: np.ndarray | None = None
    eoffsets: np.ndarray | None = None
    exs: np.ndarray | None = None
    eys: np.ndarray | None = None
    erow: np.ndarray | None = None
    ecol: np.ndarray | None = None
    ngrid: np.ndarray | None = None
    intensity: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.radius_px.size)


@dataclass(frozen=True)
class SolverSettings:
    """Numerical settings of :func:`solve_batch` (see the stage options for meaning)."""

    dark: bool = True
    fit_intensity: bool = True
    balance_weight: float = 3.0
    max_iter: int = 40
    alpha_max: float = 1.2
    restart_residual: float = 0.45
    n_restarts: int = 40
    scan_points: int = 20
    scan_lo: float = 0.05
    scan_hi: float = 8.0
    scan_stride: int = 3
    tol: float = 1e-4
    blur_px: float = 0.0
    multistart: int | None = None  # None: MULTISTART_DEFAULT without blur, 0 with blur
    multistart_keep: int = 5
    multistart_iter: int = 6
    g2_match: bool = False
    restart_noise_factor: float = 3.0
    blur_scan_hi: float = 8.0
    blur_multistart: int = 128
    blur_multistart_keep: int = 8
    blur_multistart_max_fraction: float = 0.25
    blur_multistart_min_residual: float = 0.3


@nb.njit(cache=True)
def _multistart_per_disk(offsets, data, ncontact, n_multi):
    """Multi-start budget per disk: ``n_multi``, or 0 for a disk whose fringe contrast
    (98th - 2nd percentile of its pixels) is below ``_MULTI_MIN_CONTRAST`` of the batch's
    median: such a disk shows a small fraction of a fringe order (or none: unloaded), where
    the landscape has no competing minima for the design to find."""
    n = ncontact.size
    out = np.zeros(n, np.int64)
    if n_multi <= 0:
        return out
    contrast = np.zeros(n)
    for i in range(n):
        if ncontact[i] > 0 and offsets[i + 1] - offsets[i] >= 8:
            contrast[i] = intensity_guess(data[offsets[i]:offsets[i + 1]])[0]
    loaded = contrast[contrast > 0]
    if loaded.size == 0:
        return out
    cut = _MULTI_MIN_CONTRAST * np.median(loaded)
    for i in range(n):
        if contrast[i] >= cut:
            out[i] = n_multi
    return out


@nb.njit(cache=True)
def _solve_batch(offsets, xs, ys, data, radius, ncontact, beta, ft0, alpha0, wbal, dark,
                 fit_int, max_iter, amax, tol, restart_res, n_restarts, scan_n, scan_lo,
                 scan_hi, stride, warm, frow, fcol, eoffsets, exs, eys, erow, ecol, ngrid,
                 taps, n_multi, multi_keep, multi_iter, g2_match, noise_factor, blur_hi,
                 n_blur_multi, blur_multi_keep, blur_multi_frac, blur_multi_min, a0s, b0s):
    n = radius.size
    kmax = beta.shape[1]
    ft_out = np.zeros((n, kmax))
    al_out = np.zeros((n, kmax))
    scale = np.ones(n)
    offset = np.zeros(n)
    resid = np.full(n, np.nan)
    conv = np.zeros(n, dtype=np.bool_)
    iters = np.zeros(n, dtype=np.int64)
    starts = np.zeros(n, dtype=np.int64)
    multi = _multistart_per_disk(offsets, data, ncontact, n_multi)
    for i in range(n):
        k = ncontact[i]
        if k == 0 or offsets[i + 1] - offsets[i] < 8:
            continue
        px, py, d, bz, wb = disk_view(i, offsets, xs, ys, data, radius, frow, fcol, eoffsets,
                                      exs, eys, erow, ecol, ngrid, taps, wbal)
        res = solve_disk(px, py, d, bz, radius[i], beta[i, :k].copy(), ft0[i, :k].copy(),
                         alpha0[i, :k].copy(), wb,
                         dark, fit_int, max_iter, amax, tol, restart_res, n_restarts, scan_n,
                         scan_lo, scan_hi, stride, warm[i], multi[i], multi_keep, multi_iter,
                         g2_match, noise_factor, blur_hi, a0s[i], b0s[i])
        ft_out[i, :k] = res[0]
        al_out[i, :k] = res[1]
        scale[i] = res[2]
        offset[i] = res[3]
        resid[i] = res[4]
        conv[i] = res[5]
        iters[i] = res[6]
        starts[i] = res[7]
    out = (ft_out, al_out, scale, offset, resid, conv, iters, starts)
    if n_blur_multi > 0 and taps.size > 0 and n_restarts > 0:  # the blurred design
        rescue_batch(offsets, xs, ys, data, radius, ncontact, beta, ft0, wbal, dark,
                     fit_int, max_iter, amax, tol, restart_res, n_restarts, scan_n, scan_lo,
                     scan_hi, stride, frow, fcol, eoffsets, exs, eys, erow, ecol, ngrid, taps,
                     multi_iter, g2_match, noise_factor, blur_hi,
                     _multistart_per_disk(offsets, data, ncontact, n_blur_multi),
                     blur_multi_keep, blur_multi_frac, blur_multi_min, out, a0s, b0s)
    return out


def _blur_arrays(batch: DiskBatch, blur_px: float) -> tuple:
    """The grid arrays of ``batch`` and the blur taps (empty: no blur) for the solver."""
    taps = gauss_taps(float(blur_px)) if blur_px > 0 else np.zeros(0)
    if batch.frow is None or batch.eoffsets is None:
        if blur_px > 0:
            raise ValueError("blur_px > 0 needs a batch from pack_batch (grid coordinates)")
        z = np.zeros(0, np.int64)
        return (np.zeros(batch.xs.size, np.int64), np.zeros(batch.xs.size, np.int64),
                np.zeros(batch.n + 1, np.int64), np.zeros(0), np.zeros(0), z, z,
                np.zeros(batch.n, np.int64), taps)
    return (batch.frow.astype(np.int64), batch.fcol.astype(np.int64),
            batch.eoffsets.astype(np.int64), batch.exs.astype(np.float64),
            batch.eys.astype(np.float64), batch.erow.astype(np.int64),
            batch.ecol.astype(np.int64), batch.ngrid.astype(np.int64), taps)


def _intensity_arrays(batch: DiskBatch) -> tuple[np.ndarray, np.ndarray]:
    """Per-disk intensity scale and offset of ``batch`` (scale 0: from the disk's own
    pixels)."""
    if batch.intensity is None:
        return np.zeros(batch.n), np.zeros(batch.n)
    it = np.asarray(batch.intensity, np.float64).reshape(batch.n, 2)
    return np.ascontiguousarray(it[:, 0]), np.ascontiguousarray(it[:, 1])


def multistart_starts(settings: SolverSettings) -> int:
    """Cheap multi-start design size: ``settings.multistart``, or if None
    ``MULTISTART_DEFAULT`` when no optics blur is modelled and 0 with blur (the design ranks
    its starts with the unblurred model; under blur it measured +1 point of converged disks
    for +40 % CPU at z = 4, see docs/photoelastic.md)."""
    if settings.multistart is not None:
        return int(settings.multistart)
    return 0 if settings.blur_px > 0 else MULTISTART_DEFAULT


def solve_batch(batch: DiskBatch, settings: SolverSettings = SolverSettings()) -> dict:
    """Solve every disk of ``batch``; returns arrays keyed ``ft`` (n, kmax) reduced
    forces, ``alpha`` (n, kmax) rad, ``scale``, ``offset``, ``residual`` (relative:
    sqrt(unexplained / total variance) of the masked pixels), ``lm_converged``,
    ``iterations``, ``starts``."""
    s = settings
    out = _solve_batch(
        batch.offsets.astype(np.int64), batch.xs.astype(np.float64),
        batch.ys.astype(np.float64), batch.data.astype(np.float64),
        batch.radius_px.astype(np.float64), batch.ncontact.astype(np.int64),
        batch.beta.astype(np.float64), batch.ft0.astype(np.float64),
        batch.alpha0.astype(np.float64), float(s.balance_weight), bool(s.dark),
        bool(s.fit_intensity), int(s.max_iter), float(s.alpha_max), float(s.tol),
        float(s.restart_residual), int(s.n_restarts), int(s.scan_points), float(s.scan_lo),
        float(s.scan_hi), int(s.scan_stride),
        np.zeros(batch.n, np.bool_) if batch.warm is None else batch.warm.astype(np.bool_),
        *_blur_arrays(batch, s.blur_px), multistart_starts(s), int(s.multistart_keep),
        int(s.multistart_iter), bool(s.g2_match), float(s.restart_noise_factor),
        float(s.blur_scan_hi), int(s.blur_multistart), int(s.blur_multistart_keep),
        float(s.blur_multistart_max_fraction), float(s.blur_multistart_min_residual),
        *_intensity_arrays(batch),
    )
    keys = ("ft", "alpha", "scale", "offset", "residual", "lm_converged", "iterations",
            "starts")
    return dict(zip(keys, out))


def pack_batch(
    crops: list[np.ndarray], radius_px: np.ndarray, frac_xy: np.ndarray,
    betas: list[np.ndarray], rim_frac: float = 0.1,
    ft0: list[np.ndarray] | None = None, alpha0: list[np.ndarray] | None = None,
    warm: np.ndarray | None = None, intensity: np.ndarray | None = None,
) -> DiskBatch:
    """Pack bounding-box crops (as :func:`disk_pixel_grid` lays them out, margin 1 px)
    into a :class:`DiskBatch`, keeping the pixels inside ``(1 - rim_frac) R``.

    ``frac_xy`` (n, 2): sub-pixel offset of each centre from its grid's middle pixel.
    ``warm`` (n,) bool: ``ft0``/``alpha0`` of these disks are previous solutions.
    ``intensity`` (n, 2) or (2,): intensity scale and offset (:attr:`DiskBatch.intensity`).
    """
    from granlab.core.kernels.photoelastic import disk_pixel_grid

    n = len(crops)
    kmax = max([len(b) for b in betas] + [1])
    xs, ys, data, offsets = [], [], [], [0]
    frow, fcol, exs, eys, erow, ecol, eoffsets, ngrid = [], [], [], [], [], [], [0], []
    for c, r, (fx, fy) in zip(crops, radius_px, frac_xy):
        dx, dy, inside = disk_pixel_grid(float(r), float(fx), float(fy))
        if dx.shape != c.shape:
            raise ValueError(f"crop shape {c.shape} does not match the disk grid {dx.shape}")
        m = (dx**2 + dy**2 <= ((1.0 - rim_frac) * r) ** 2) & np.isfinite(c)
        xs.append(dx[m])
        ys.append(-dy[m])
        data.append(c[m])
        offsets.append(offsets[-1] + int(m.sum()))
        rows, cols = np.nonzero(m)
        frow.append(rows)
        fcol.append(cols)
        rows, cols = np.nonzero(inside)
        exs.append(dx[inside])
        eys.append(-dy[inside])
        erow.append(rows)
        ecol.append(cols)
        eoffsets.append(eoffsets[-1] + rows.size)
        ngrid.append(dx.shape[0])
    beta = np.zeros((n, kmax))
    f0 = np.zeros((n, kmax))
    a0 = np.zeros((n, kmax))
    nc = np.zeros(n, dtype=np.int64)
    for i, b in enumerate(betas):
        k = len(b)
        nc[i] = k
        beta[i, :k] = b
        if ft0 is not None and ft0[i] is not None:
            f0[i, :k] = ft0[i]
        if alpha0 is not None and alpha0[i] is not None:
            a0[i, :k] = alpha0[i]

    def cat(v, dtype=float):
        return np.concatenate(v).astype(dtype) if v else np.zeros(0, dtype)

    return DiskBatch(np.asarray(offsets, np.int64), cat(xs), cat(ys), cat(data),
                     np.asarray(radius_px, float), nc, beta, f0, a0,
                     None if warm is None else np.asarray(warm, bool).reshape(n),
                     cat(frow, np.int64), cat(fcol, np.int64), np.asarray(eoffsets, np.int64),
                     cat(exs), cat(eys), cat(erow, np.int64), cat(ecol, np.int64),
                     np.asarray(ngrid, np.int64),
                     None if intensity is None else np.broadcast_to(
                         np.asarray(intensity, float), (n, 2)).copy())
