"""The photoelastic forward model: the one fringe kernel of granlab (DESIGN.md §5).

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
    dx = off[None, :] - x0_frac
    dy = off[:, None] - y0_frac
    dx, dy = np.broadcast_arrays(dx, dy)
    return dx, dy, dx**2 + dy**2 <= radius_px**2


def render_disk_fringes(
    radius_px: float, pixel_size_m: float, beta: np.ndarray, alpha: np.ndarray,
    f: np.ndarray, f_sigma_n_per_m: float, field: str = "dark",
    x0_frac: float = 0.0, y0_frac: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Fringe image of one disk on its bounding-box grid: (intensity, inside mask)."""
    dx, dy, inside = disk_pixel_grid(radius_px, x0_frac, y0_frac)
    xm, ym = dx * pixel_size_m, -dy * pixel_size_m  # image rows down -> cell y up
    sxx, sxy, syy = flamant_stress(xm, ym, radius_px * pixel_size_m, beta, alpha, f)
    inten = fringe_intensity(principal_difference(sxx, sxy, syy), f_sigma_n_per_m, field)
    return np.where(inside, inten, 0.0), inside
