"""Per-contact force uncertainties from the fit's Jacobian at the solution.

The model of a disk is ``offset + scale * sin^2(pi |S(p)|)`` (dark field) with ``S`` the
two phase-setting stress combinations, linear in the Cartesian reduced contact forces
``p = (u_1..u_k, v_1..v_k)`` (:mod:`granlab.plugins.force_solver.linear_lm`). At the solution
the Jacobian of the pixel residuals is ``J = scale * pi sin(2 pi |S|) / |S| (A MA + B MB)``
(plus the columns of scale and offset where they were fitted), the force and torque
balance rows ``W`` enter as in the fit, and the covariance of ``p`` is
``sigma^2 (J^T J + W^T W)^-1`` with ``sigma^2`` the residual variance per pixel
(sum of squares over pixels - parameters), never below the frame's pixel noise
squared (so a noise-free image does not claim certainty its quantisation cannot give).
Normal and tangential parts are projections of ``(u_m, v_m)`` on the inward normal and
the tangent: their standard errors follow from the contact's 2x2 block.
"""

from __future__ import annotations

import numpy as np

from granlab.core.imaging.photoelastic import flamant_geometry


def contact_sem(xs: np.ndarray, ys: np.ndarray, data: np.ndarray, radius_px: float,
                beta: np.ndarray, ft: np.ndarray, alpha: np.ndarray, intensity: tuple,
                balance_weight: float, noise: float, dark: bool = True,
                ) -> tuple[np.ndarray, np.ndarray]:
    """Standard errors (reduced force units) of the normal and tangential force of every
    contact of one fitted disk.

    Parameters
    ----------
    xs, ys : (P,) fitted pixel positions relative to the centre, px, cell axes (y up).
    data : (P,) their measured intensity.
    radius_px : disk radius, px.
    beta, ft, alpha : (k,) rim angles (rad), reduced forces, force angles (rad).
    intensity : (scale, offset, fitted) of the solution; ``fitted`` adds their columns.
    balance_weight : weight of the balance rows in the fit (per row).
    noise : floor of the per-pixel residual standard deviation (intensity units).

    Returns
    -------
    f_n_sem, f_t_sem : (k,) standard errors; inf where the fit does not determine them.
    """
    k = beta.size
    scale, offset, fitted = intensity
    ma, mb = flamant_geometry(xs, ys, float(radius_px), beta, float(radius_px) / 200.0)
    ang = beta + np.pi + alpha
    pv = np.concatenate((ft * np.cos(ang), ft * np.sin(ang)))
    a_s, b_s = ma @ pv, mb @ pv
    ds = np.maximum(np.hypot(a_s, b_s), 1e-12)
    fr = np.sin(np.pi * ds) ** 2 if dark else np.cos(np.pi * ds) ** 2
    d = np.pi * np.sin(2.0 * np.pi * ds) / ds * (1.0 if dark else -1.0)
    npar = 2 * k + (2 if fitted else 0)
    jac = np.empty((fr.size, npar))  # scale d (a_s MA + b_s MB), then fr and 1 if fitted
    force = jac[:, :2 * k]
    np.multiply(a_s[:, None], ma, out=force)
    force += np.multiply(b_s[:, None], mb, out=mb)
    force *= (scale * d)[:, None]
    if fitted:
        jac[:, 2 * k] = fr
        jac[:, 2 * k + 1] = 1.0
    res = offset + scale * fr - data
    dof = max(data.size - npar, 1)
    sigma2 = max(float(res @ res) / dof, float(noise) ** 2, 1e-18)
    h = jac.T @ jac
    bal = np.zeros((3, npar))  # the force and torque balance rows of the fit
    bal[0, :k] = bal[1, k:2 * k] = balance_weight
    bal[2, :k] = balance_weight * np.sin(beta)
    bal[2, k:2 * k] = -balance_weight * np.cos(beta)
    h = h + bal.T @ bal
    try:
        cov = sigma2 * np.linalg.inv(h)
    except np.linalg.LinAlgError:
        return np.full(k, np.inf), np.full(k, np.inf)
    nx, ny = -np.cos(beta), -np.sin(beta)  # inward normal; tangent (-ny, nx)
    m = np.arange(k)
    c00, c01 = cov[m, m], cov[m, k + m]  # each contact's 2x2 block of (u_m, v_m)
    c10, c11 = cov[k + m, m], cov[k + m, k + m]
    sem_n = np.sqrt(np.maximum(_quad(nx, ny, c00, c01, c10, c11), 0.0))
    sem_t = np.sqrt(np.maximum(_quad(-ny, nx, c00, c01, c10, c11), 0.0))
    bad = ~np.isfinite(sem_n) | ~np.isfinite(sem_t)
    sem_n[bad] = np.inf
    sem_t[bad] = np.inf
    return sem_n, sem_t


def _quad(ex, ey, c00, c01, c10, c11):
    """e^T C e of (k,) vectors e and 2x2 blocks C, summed as ``e @ C @ e``."""
    return (ex * c00 + ey * c10) * ex + (ex * c01 + ey * c11) * ey
