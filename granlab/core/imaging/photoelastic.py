"""The photoelastic forward model: the one fringe kernel of granlab (docs/photoelastic.md).

Conventions (docs/photoelastic.md):

* A disk of radius ``R`` (m) centred at the origin of its local frame (cell axes:
  x right, y up). Contact k sits on the rim at angle ``beta_k`` (rad, CCW from +x).
* Its force has magnitude ``f_k`` >= 0 (N, the total force over the disk thickness)
  and acts along the inward normal rotated by ``alpha_k`` (CCW positive): normal
  part ``f cos(alpha)``, tangential part ``f sin(alpha)``.
* 2-D stress (force per length, N/m) is the superposition of Flamant point loads:
  ``sigma_rhorho = -(2 f / pi) cos(theta) / rho`` about the contact point, theta the
  angle from the line of action; the isotropic rim correction does not change
  sigma1 - sigma2 and is left out.
* Dark field ``I = sin^2(pi (sigma1 - sigma2) / f_sigma)``, bright field ``cos^2``;
  ``f_sigma`` (N/m) is the material fringe constant (thickness-independent here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def force_directions(beta: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Unit vectors (k, 2) of the forces: inward normal at ``beta`` rotated by ``alpha``."""
    ang = np.asarray(beta, float) + np.pi + np.asarray(alpha, float)
    return np.stack([np.cos(ang), np.sin(ang)], axis=-1)


def flamant_stress(
    x: np.ndarray, y: np.ndarray, radius_m: float,
    beta: np.ndarray, alpha: np.ndarray, f_n: np.ndarray, rho_min_m: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """2-D stress (sxx, sxy, syy) in N/m at local points (x, y) (m) of a loaded disk.

    ``f_n`` here is the force magnitude f (N) of each contact. Points closer than
    ``rho_min_m`` (default R/200) to a contact are clipped to that distance.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    beta = np.atleast_1d(np.asarray(beta, float))
    alpha = np.atleast_1d(np.asarray(alpha, float))
    f = np.atleast_1d(np.asarray(f_n, float))
    rho_min = radius_m / 200.0 if rho_min_m is None else rho_min_m
    d = force_directions(beta, alpha)
    sxx = np.zeros(np.broadcast(x, y).shape)
    sxy = np.zeros_like(sxx)
    syy = np.zeros_like(sxx)
    for k in range(beta.size):
        cx, cy = radius_m * np.cos(beta[k]), radius_m * np.sin(beta[k])
        rx, ry = x - cx, y - cy
        rho = np.maximum(np.hypot(rx, ry), rho_min)
        ux, uy = rx / rho, ry / rho
        cos_t = ux * d[k, 0] + uy * d[k, 1]
        s = -(2.0 * f[k] / np.pi) * cos_t / rho
        sxx += s * ux * ux
        sxy += s * ux * uy
        syy += s * uy * uy
    return sxx, sxy, syy


def principal_difference(sxx: np.ndarray, sxy: np.ndarray, syy: np.ndarray) -> np.ndarray:
    """sigma1 - sigma2 >= 0 of a 2-D stress tensor field."""
    return np.sqrt((sxx - syy) ** 2 + 4.0 * sxy**2)


def fringe_intensity(dsigma_n_per_m: np.ndarray, f_sigma_n_per_m: float,
                     field: str = "dark") -> np.ndarray:
    """Photoelastic intensity in [0, 1] for a principal stress difference (N/m)."""
    phase = np.pi * np.asarray(dsigma_n_per_m, float) / f_sigma_n_per_m
    return np.sin(phase) ** 2 if field == "dark" else np.cos(phase) ** 2


def disk_pixel_grid(radius_px: float, x0_frac: float = 0.0, y0_frac: float = 0.0,
                    margin_px: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel offsets (dx, dy) from a centre at fractional offset, and the inside mask.

    Returns arrays of shape (n, n) covering the disk's bounding box; dy is in image
    rows (downward).
    """
    h = int(np.ceil(radius_px)) + margin_px
    off = np.arange(-h, h + 1, dtype=float)
    dx = np.empty((off.size, off.size))
    dy = np.empty((off.size, off.size))
    dx[:] = off[None, :] - x0_frac
    dy[:] = off[:, None] - y0_frac
    return dx, dy, dx**2 + dy**2 <= radius_px**2


def render_disk_fringes(
    radius_px: float, pixel_size_m: float, beta: np.ndarray, alpha: np.ndarray,
    f: np.ndarray, f_sigma_n_per_m: float, field: str = "dark",
    centre_frac: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Fringe image of one disk on its bounding-box grid: (intensity, inside mask).

    ``centre_frac``: the centre's sub-pixel offset (x, y) from the grid's middle pixel, px.
    """
    dx, dy, inside = disk_pixel_grid(radius_px, *centre_frac)
    xm, ym = dx * pixel_size_m, -dy * pixel_size_m  # image rows down -> cell y up
    sxx, sxy, syy = flamant_stress(xm, ym, radius_px * pixel_size_m, beta, alpha, f)
    inten = fringe_intensity(principal_difference(sxx, sxy, syy), f_sigma_n_per_m, field)
    return np.where(inside, inten, 0.0), inside


# ---------------------------------------------------------------------------
# The full disk model: per-disk intensity scale and offset, optional Gaussian blur
# of the optics, rim mask, dark/bright field, and its analytic Jacobian.
#
# Internally the kernels work in pixel units: positions in px (cell axes, y up) and
# the reduced force ``ft = f / (f_sigma * pixel_size)`` (dimensionless), so that the
# optical phase is ``phi = pi * dsigma / f_sigma = 2 ft g / rho_px`` with g the
# Flamant angular factor. The numba functions below are the single implementation
# used by the numpy API and by the batched inverse solver (granlab.plugins.force_solver).
# ---------------------------------------------------------------------------

import numba as nb  # noqa: E402

import granlab.core.engine.numba_cache  # noqa: E402, F401 - stamps the kernels' disk cache

_TWO_OVER_PI = 2.0 / np.pi


# Taylor coefficients of sin(z) / z in z^2 up to z^12: |error| < 7e-10 for |z| <= pi/2
_SIN_TAYLOR = (1.0, -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0,
               -1.0 / 39916800.0, 1.0 / 6227020800.0)


@nb.njit(cache=True, fastmath=True)
def sin_pi(x):
    """sin(pi x) of a float ``x``, to within 1e-9: x reduced to [-1/2, 1/2] about the
    nearest integer n, a degree-13 Taylor polynomial, sign (-1)^n. A polynomial, not the
    libm call, so that the solver's pixel loops (phase -> fringe, millions of evaluations
    per disk) vectorise; the renderer of the twin keeps ``np.sin``."""
    n = np.floor(x + 0.5)
    z = np.pi * (x - n)
    z2 = z * z
    c = _SIN_TAYLOR
    p = z * (c[0] + z2 * (c[1] + z2 * (c[2] + z2 * (c[3] + z2 * (c[4] + z2 * (c[5]
                                                                        + z2 * c[6]))))))
    odd = n - 2.0 * np.floor(0.5 * n)  # 0 or 1
    return p * (1.0 - 2.0 * odd)


@nb.njit(cache=True, fastmath=True)
def grid_model(xs, ys, radius_px, beta, alpha, ft, dark, want_jac):
    """Reduced intensity sin^2/cos^2 of the phase on flat pixel arrays, and the
    derivatives d(fringe)/d(ft_m), d(fringe)/d(alpha_m) (n, 2k) if ``want_jac``.

    ``xs, ys`` (n,) px (cell axes) from the disk centre; ``radius_px``; ``beta``,
    ``alpha`` (k,) rad; ``ft`` (k,) reduced forces; distances to a contact clipped at
    ``radius_px / 200``. Returns (fringe (n,), jac (n, 2k) or (0, 2k))."""
    rho_min = radius_px / 200.0
    k = beta.size
    cb = np.cos(beta)
    sb = np.sin(beta)
    ang = beta + np.pi + alpha
    cd = np.cos(ang)
    sd = np.sin(ang)
    n = xs.size
    out = np.empty(n)
    jac = np.zeros((n, 2 * k)) if want_jac else np.zeros((0, 2 * k))
    ga = np.empty(k)
    gb = np.empty(k)
    pa = np.empty(k)
    pb = np.empty(k)
    for p in range(n):
        x = xs[p]
        y = ys[p]
        a = 0.0
        b = 0.0
        for m in range(k):
            rx = x - radius_px * cb[m]
            ry = y - radius_px * sb[m]
            rho = max(np.sqrt(rx * rx + ry * ry), rho_min)
            ux = rx / rho
            uy = ry / rho
            e1 = ux * ux - uy * uy
            e2 = 2.0 * ux * uy
            g = -_TWO_OVER_PI * (ux * cd[m] + uy * sd[m]) / rho
            gp = -_TWO_OVER_PI * (-ux * sd[m] + uy * cd[m]) / rho
            a += ft[m] * g * e1
            b += ft[m] * g * e2
            ga[m] = g * e1
            gb[m] = g * e2
            pa[m] = ft[m] * gp * e1
            pb[m] = ft[m] * gp * e2
        ds = np.sqrt(a * a + b * b)
        phi = np.pi * ds
        s = np.sin(phi)
        c = np.cos(phi)
        out[p] = s * s if dark else c * c
        if want_jac:
            dphi = np.pi * (2.0 * s * c) / max(ds, 1e-12)
            if not dark:
                dphi = -dphi
            for m in range(k):
                jac[p, m] = dphi * (a * ga[m] + b * gb[m])
                jac[p, k + m] = dphi * (a * pa[m] + b * pb[m])
    return out, jac


@nb.njit(cache=True, fastmath=True)
def flamant_geometry(xs, ys, radius_px, beta, rho_min):
    """Linear map from Cartesian contact forces to the phase-setting stress combinations.

    The Flamant stress is linear in ``p = (u_1..u_k, v_1..v_k)``, the x and y components of
    the reduced contact forces (see :func:`grid_model`): ``sxx - syy = MA @ p`` and
    ``2 sxy = MB @ p`` on the flat pixel arrays ``xs, ys`` (px, cell axes), contacts at rim
    angles ``beta`` (rad) of a disk of ``radius_px``; ``rho`` clipped at ``rho_min`` (px).
    Returns (MA, MB), each (n, 2k); ``grid_model``'s phase is ``pi * |(MA p, MB p)|``.
    """
    k = beta.size
    n = xs.size
    ma = np.empty((n, 2 * k))
    mb = np.empty((n, 2 * k))
    for m in range(k):
        cx = radius_px * np.cos(beta[m])
        cy = radius_px * np.sin(beta[m])
        for p in range(n):
            rx = xs[p] - cx
            ry = ys[p] - cy
            rho = max(np.sqrt(rx * rx + ry * ry), rho_min)
            ux = rx / rho
            uy = ry / rho
            e1 = ux * ux - uy * uy
            e2 = 2.0 * ux * uy
            px = -_TWO_OVER_PI * ux / rho
            py = -_TWO_OVER_PI * uy / rho
            ma[p, m] = px * e1
            ma[p, k + m] = py * e1
            mb[p, m] = px * e2
            mb[p, k + m] = py * e2
    return ma, mb


def _gauss_blur(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """Separable Gaussian blur over the first two axes (zero outside the grid)."""
    if sigma_px <= 0:
        return img
    from scipy.ndimage import gaussian_filter1d

    out = gaussian_filter1d(img, sigma_px, axis=0, mode="constant", truncate=3.0)
    return gaussian_filter1d(out, sigma_px, axis=1, mode="constant", truncate=3.0)


def rim_mask(radius_px: float, rim_frac: float = 0.0, x0_frac: float = 0.0,
             y0_frac: float = 0.0, margin_px: int = 1) -> np.ndarray:
    """Mask (n, n) of the disk's bounding-box grid inside ``(1 - rim_frac) * radius_px``.

    The rim band is left out of fits: its pixels mix disk and background and hold the
    unresolved singularities at the contacts.
    """
    dx, dy, _ = disk_pixel_grid(radius_px, x0_frac, y0_frac, margin_px)
    return dx**2 + dy**2 <= ((1.0 - rim_frac) * radius_px) ** 2


@dataclass(frozen=True)
class DiskOptics:
    """How one disk's fringes reach the image (:func:`disk_model`).

    ``field``: ``"dark"`` or ``"bright"``; ``x0_frac``, ``y0_frac``: the centre's
    sub-pixel offset from the grid's middle pixel (px); ``scale``, ``offset``: intensity
    of a full fringe and of the black level (image units); ``blur_px``: Gaussian blur of
    the optics (standard deviation, px; 0 = none); ``rim_frac``: rim band left out,
    as a fraction of the radius.
    """

    field: str = "dark"
    x0_frac: float = 0.0
    y0_frac: float = 0.0
    scale: float = 1.0
    offset: float = 0.0
    blur_px: float = 0.0
    rim_frac: float = 0.0


def disk_model(
    radius_px: float, pixel_size_m: float, beta: np.ndarray, alpha: np.ndarray,
    f: np.ndarray, f_sigma_n_per_m: float, optics: DiskOptics = DiskOptics(),
    jacobian: bool = False,
):
    """Image of one disk on its bounding-box grid, with the optics (:class:`DiskOptics`).

    ``I = offset + scale * sin^2(pi (sigma1 - sigma2) / f_sigma)`` (``cos^2`` in bright
    field) inside the disk, blurred by a Gaussian of standard deviation ``blur_px``
    (px; 0 = none) and set to 0 outside the mask of radius ``(1 - rim_frac) R``.

    Parameters
    ----------
    radius_px : disk radius, px.   pixel_size_m : m/px.
    beta, alpha, f : (k,) rim angles (rad), force angles (rad), force magnitudes (N).
    f_sigma_n_per_m : fringe constant, N/m.
    jacobian : also return the analytic Jacobian.

    Returns
    -------
    image : (n, n) float64;  mask : (n, n) bool;  and if ``jacobian``, ``jac`` of
    shape (n, n, 2k + 2): d image / d f_m (1/N) for m < k, d image / d alpha_m (1/rad)
    for k <= m < 2k, then d image / d scale and d image / d offset.
    """
    field, x0_frac, y0_frac = optics.field, optics.x0_frac, optics.y0_frac
    scale, offset, blur_px = optics.scale, optics.offset, optics.blur_px
    beta = np.atleast_1d(np.asarray(beta, float))
    alpha = np.atleast_1d(np.asarray(alpha, float))
    f = np.atleast_1d(np.asarray(f, float))
    k = beta.size
    dx, dy, inside = disk_pixel_grid(radius_px, x0_frac, y0_frac)
    unit = f_sigma_n_per_m * pixel_size_m  # N per reduced force unit
    xs = dx.ravel().astype(float)
    ys = (-dy).ravel().astype(float)
    fr, jr = grid_model(xs, ys, float(radius_px), beta, alpha, f / unit, field == "dark",
                         bool(jacobian))
    shape = dx.shape
    fringe = np.where(inside, fr.reshape(shape), 0.0)
    img = _gauss_blur(scale * fringe + offset * inside, blur_px)
    mask = rim_mask(radius_px, optics.rim_frac, x0_frac, y0_frac)
    image = np.where(mask, img, 0.0)
    if not jacobian:
        return image, mask
    jac = np.zeros(shape + (2 * k + 2,))
    cols = jr.reshape(shape + (2 * k,)) * inside[..., None]
    jac[..., :k] = scale * cols[..., :k] / unit
    jac[..., k:2 * k] = scale * cols[..., k:]
    jac[..., 2 * k] = fringe
    jac[..., 2 * k + 1] = inside
    if blur_px > 0:
        for c in range(jac.shape[-1]):
            jac[..., c] = _gauss_blur(jac[..., c], blur_px)
    return image, mask, jac * mask[..., None]


def gsquared(image: np.ndarray) -> np.ndarray:
    """Gradient squared G^2 per pixel, 4-direction stencil (PeGS), edges zero.

    ``G2 = [(I[x+1]-I[x-1])^2 + (I[y+1]-I[y-1])^2 + ((I[x+1,y+1]-I[x-1,y-1])^2
    + (I[x+1,y-1]-I[x-1,y+1])^2) / 2] / 4`` on an (H, W) image, or on each image of a
    stack (..., H, W) (intensity^2 per px^2).
    """
    im = np.asarray(image, float)
    g = np.zeros_like(im)
    t = np.subtract(im[..., 1:-1, 2:], im[..., 1:-1, :-2])
    u = np.subtract(im[..., 2:, 1:-1], im[..., :-2, 1:-1])
    t *= t
    u *= u
    t += u  # gx^2 + gy^2
    u = np.subtract(im[..., 2:, 2:], im[..., :-2, :-2], out=u)
    v = np.subtract(im[..., :-2, 2:], im[..., 2:, :-2])
    u *= u
    v *= v
    u += v  # d1^2 + d2^2
    u *= 0.5
    t += u
    t /= 4.0
    g[..., 1:-1, 1:-1] = t
    return g
