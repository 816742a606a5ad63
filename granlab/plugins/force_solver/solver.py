"""Batched photoelastic inverse solver (numba): Levenberg–Marquardt per disk.

Each disk's residual vector is the masked image minus the model of
:func:`granlab.core.imaging.photoelastic.grid_model` (offset + scale * fringe), plus
three weighted rows of force and torque balance; the Jacobian is analytic. The LM
iterations run on the Cartesian force components, in which the stress is linear
(:mod:`granlab.plugins.force_solver.linear_lm`, geometry from
:func:`granlab.core.imaging.photoelastic.flamant_geometry`). Disks
are solved in one compiled call over a packed batch (no Python per disk); frames run
in parallel through the pipeline's executors. With ``SolverSettings.blur_px > 0`` every
polished start ends with a Levenberg–Marquardt pass on the blurred model
(:func:`granlab.plugins.force_solver.linear_lm.lm_blurred`), the optics blur of
:func:`granlab.core.imaging.photoelastic.disk_model`.

Modules: this one packs the batch (:class:`DiskBatch`, :func:`pack_batch`) and turns it
and the :class:`SolverSettings` into the compiled side's structures
(:mod:`granlab.plugins.force_solver.kernel_types`);
:mod:`granlab.plugins.force_solver.batch_kernels` loops over its disks;
:mod:`granlab.plugins.force_solver.disk_solve` is the per-disk driver (starts, restarts, the
blurred final pass, the cheap multi-start design of
:mod:`granlab.plugins.force_solver.multistart`); :mod:`granlab.plugins.force_solver.scans` holds the
guesses, costs, per-contact scans and the geometry-matched G^2 total it uses; with the
optics blur, :mod:`granlab.plugins.force_solver.blur_rescue` is a second pass over the solved
batch for the disks that all starts missed (the blurred-ranked multi-start design).

Units inside: pixels and the reduced force ``ft = f / (f_sigma * pixel_size)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from granlab.plugins.force_solver.batch_kernels import (  # noqa: F401  (_multistart_per_disk)
    _model_aware_restarts,
    _multistart_per_disk,
    deferred_on,
    fit_packed,
    multistart_per_disk,
    solve_packed,
)
from granlab.plugins.force_solver.blur_rescue import rescue_batch
from granlab.plugins.force_solver.kernel_types import Batch, Settings
from granlab.plugins.force_solver.linear_lm import gauss_taps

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
        :func:`granlab.plugins.force_solver.intensity.frame_intensity`); the fit keeps the scale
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
    restart_model_factor: float = 0.0
    blur_scan_hi: float = 8.0
    blur_multistart: int = 128
    blur_multistart_keep: int = 8
    blur_multistart_max_fraction: float = 0.25
    blur_multistart_min_residual: float = 0.3


def kernel_settings(settings: SolverSettings) -> Settings:
    """The compiled solver's :class:`~granlab.plugins.force_solver.kernel_types.Settings` of
    ``settings``: every field cast to its one type (bool, int64, float64), so that the
    kernels compile once whatever Python types the settings were given in; the cheap
    multi-start budget resolved (:func:`multistart_starts`)."""
    s = settings
    return Settings(
        dark=bool(s.dark), fit_intensity=bool(s.fit_intensity),
        balance_weight=float(s.balance_weight), max_iter=int(s.max_iter),
        alpha_max=float(s.alpha_max), tol=float(s.tol),
        restart_residual=float(s.restart_residual), n_restarts=int(s.n_restarts),
        scan_points=int(s.scan_points), scan_lo=float(s.scan_lo), scan_hi=float(s.scan_hi),
        scan_stride=int(s.scan_stride), multistart=multistart_starts(s),
        multistart_keep=int(s.multistart_keep), multistart_iter=int(s.multistart_iter),
        g2_match=bool(s.g2_match), restart_noise_factor=float(s.restart_noise_factor),
        restart_model_factor=float(s.restart_model_factor),
        blur_scan_hi=float(s.blur_scan_hi), blur_multistart=int(s.blur_multistart),
        blur_multistart_keep=int(s.blur_multistart_keep),
        blur_multistart_max_fraction=float(s.blur_multistart_max_fraction),
        blur_multistart_min_residual=float(s.blur_multistart_min_residual))


def _c(a, dtype) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=dtype)


def kernel_batch(batch: DiskBatch, blur_px: float) -> Batch:
    """The compiled solver's :class:`~granlab.plugins.force_solver.kernel_types.Batch` of
    ``batch``: C-contiguous int64 / float64 / bool arrays, the blur taps of ``blur_px``
    (empty: no blur), intensity rows (scale 0: from each disk's own pixels)."""
    n = batch.n
    taps = gauss_taps(float(blur_px)) if blur_px > 0 else np.zeros(0)
    if batch.frow is None or batch.eoffsets is None:
        if blur_px > 0:
            raise ValueError("blur_px > 0 needs a batch from pack_batch (grid coordinates)")
        z = np.zeros(0, np.int64)
        grid = (np.zeros(batch.xs.size, np.int64), np.zeros(batch.xs.size, np.int64),
                np.zeros(n + 1, np.int64), np.zeros(0), np.zeros(0), z, z,
                np.zeros(n, np.int64))
    else:
        grid = (_c(batch.frow, np.int64), _c(batch.fcol, np.int64),
                _c(batch.eoffsets, np.int64), _c(batch.exs, np.float64),
                _c(batch.eys, np.float64), _c(batch.erow, np.int64),
                _c(batch.ecol, np.int64), _c(batch.ngrid, np.int64))
    if batch.intensity is None:
        scale0, offset0 = np.zeros(n), np.zeros(n)
    else:
        it = np.asarray(batch.intensity, np.float64).reshape(n, 2)
        scale0, offset0 = _c(it[:, 0], np.float64), _c(it[:, 1], np.float64)
    warm = np.zeros(n, np.bool_) if batch.warm is None else _c(batch.warm, np.bool_)
    return Batch(_c(batch.offsets, np.int64), _c(batch.xs, np.float64),
                 _c(batch.ys, np.float64), _c(batch.data, np.float64),
                 _c(batch.radius_px, np.float64), _c(batch.ncontact, np.int64),
                 _c(batch.beta, np.float64), _c(batch.ft0, np.float64),
                 _c(batch.alpha0, np.float64), warm, *grid, _c(taps, np.float64), scale0,
                 offset0)


_solve_batch = solve_packed  # the name the stage's warm-up list knows


def multistart_starts(settings: SolverSettings) -> int:
    """Cheap multi-start design size: ``settings.multistart``, or if None
    ``MULTISTART_DEFAULT`` when no optics blur is modelled and 0 with blur (the design ranks
    its starts with the unblurred model; under blur it measured +1 point of converged disks
    for +40 % CPU at z = 4, see docs/photoelastic.md)."""
    if settings.multistart is not None:
        return int(settings.multistart)
    return 0 if settings.blur_px > 0 else MULTISTART_DEFAULT


def rescue_on(settings: SolverSettings) -> bool:
    """Whether a solve with ``settings`` runs the blurred multi-start pass
    (:mod:`granlab.plugins.force_solver.blur_rescue`)."""
    return settings.blur_multistart > 0 and settings.blur_px > 0 and settings.n_restarts > 0


def jit_kernels(settings: SolverSettings) -> list:
    """The numba kernels a solve with ``settings`` calls from Python (the optional pass's
    only when it is on)."""
    out = [fit_packed, gauss_taps]
    if deferred_on(settings):
        out.append(_model_aware_restarts)  # the deferred restarts (batch_kernels)
    if rescue_on(settings):
        out += [multistart_per_disk, rescue_batch]
    return out


def warm_up(settings: SolverSettings) -> None:
    """Compile (or load from the cache) every kernel a solve with ``settings`` calls, by
    solving two small noise-free synthetic disks with them (whatever disks a frame
    holds: a warm-up on a frame's first disks may fit none, e.g. all unloaded)."""
    from .synthetic import synthetic_disks

    disks = synthetic_disks(2, seed=0, pixel_size_m=2e-4, f_sigma_n_per_m=250.0,
                            k_range=(3, 3), blur_px=float(settings.blur_px),
                            field="dark" if settings.dark else "bright")
    batch = pack_batch([d["image"] for d in disks], np.array([d["radius_px"] for d in disks]),
                       np.array([[d["x0_frac"], d["y0_frac"]] for d in disks]),
                       [d["beta"] for d in disks])
    solve_batch(batch, settings)


def solve_batch(batch: DiskBatch, settings: SolverSettings = SolverSettings()) -> dict:
    """Solve every disk of ``batch``; returns arrays keyed ``ft`` (n, kmax) reduced
    forces, ``alpha`` (n, kmax) rad, ``scale``, ``offset``, ``residual`` (relative:
    sqrt(unexplained / total variance) of the masked pixels), ``lm_converged``,
    ``iterations``, ``starts``.

    The disks are fitted by :func:`~.batch_kernels.solve_packed`; with the optics blur
    (``settings.blur_px > 0``) and ``settings.blur_multistart > 0`` the disks whose fits
    all failed then get the blurred multi-start pass
    (:func:`~granlab.plugins.force_solver.blur_rescue.rescue_batch`), compiled only when on."""
    b = kernel_batch(batch, settings.blur_px)
    cfg = kernel_settings(settings)
    out = solve_packed(b, cfg)
    if rescue_on(settings):
        rescue_batch(b, cfg, multistart_per_disk(b, cfg.blur_multistart), out)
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
    from granlab.core.imaging.photoelastic import disk_pixel_grid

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
