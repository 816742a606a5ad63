"""Which contacts' tangential forces the fringes determine: a likelihood-ratio test.

A contact's force angle ``alpha`` is a free parameter of the fringe fit, bounded by
``|alpha| <= alpha_max``. Where the fringes do not determine it (weak or sparse
fringes, several contacts whose tangential parts trade off, a model that does not
quite fit the real disk) the fit puts it wherever the residual is marginally lower,
often at the bound. This module tests, per disk, the hypothesis ``alpha = 0`` for its
contacts against the fit with free angles, and keeps a free angle only where the
fringes reject that hypothesis.

The test. Both fits are refitted here with the same model, pixels and balance rows
(:func:`refit`), so their residual sums of squares ``RSS_0`` (angles of the set ``C``
held at 0) and ``RSS_1`` (all free) are comparable. Under the hypothesis
``(RSS_0 - RSS_1) / (sigma^2 c)`` follows a chi-square distribution with ``|C|``
degrees of freedom, with ``sigma^2`` the residual variance per pixel of the free fit
(never below the pixel noise squared) and ``c`` the residuals' correlation area in
pixels (:func:`correlation_area`): blur, JPEG blocks, resampling and above all the
misfit of a model to a real disk make neighbouring residuals alike, so ``P`` pixels
carry only about ``P / c`` independent ones. The angles of ``C`` are set to 0 when the
statistic is below the chi-square quantile at ``1 - level``.

The set ``C`` is first every contact (one refit decides where no angle is determined);
if that is rejected, ``C`` is grown by backward elimination: at each step the contact
whose angle held at 0 raises the cost least is added, while the joint hypothesis for
the whole set is not rejected. With a screen (:mod:`.angle_screen`) the hypotheses whose
quadratic statistic is far above their threshold are rejected without a refit.

The refits hold an angle at its bound ``alpha_max`` while the cost's gradient points
past it (an active bound), so they converge instead of zig-zagging along the bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from granlab.core.imaging.photoelastic import flamant_geometry

from .angle_screen import QuadraticCost, blur_matrix

#: with the screen, a refit stops once an iteration lowers its cost by less than this
#: fraction of the residual variance per pixel (the test statistic by less than this
#: over the correlation area)
TOLERANCE = 0.01


@dataclass(frozen=True)
class DiskPixels:
    """One disk's fit inputs for :func:`refit` (px, cell axes, y up).

    ``xs, ys, data``: the fitted pixels (P,); ``radius_px``; ``beta`` (k,) rim angles
    (rad); ``dark``: dark field; ``blur``: None, or (sigma_px, ngrid, (erow, ecol),
    (frow, fcol), (exs, eys)) -- the optics blur, the disk's bounding-box grid side,
    grid rows/columns of its eval pixels (all inside the disk) and of the fitted ones,
    and the eval pixels' positions; ``balance_weight``: weight of each balance row.
    """

    xs: np.ndarray
    ys: np.ndarray
    data: np.ndarray
    radius_px: float
    beta: np.ndarray
    dark: bool = True
    blur: tuple | None = None
    balance_weight: float = 0.0


@dataclass
class Fit:
    """Result of :func:`refit`: reduced forces and angles (k,), intensity, the pixel
    residual sum of squares, the cost (that plus the balance rows' squares) and the
    pixel residuals (P,)."""

    ft: np.ndarray
    alpha: np.ndarray
    scale: float
    offset: float
    rss: float
    cost: float
    residual: np.ndarray


def _balance(beta: np.ndarray, w: float) -> np.ndarray:
    k = beta.size
    bal = np.zeros((3, 2 * k))
    bal[0, :k] = bal[1, k:] = w
    bal[2, :k] = w * np.sin(beta)
    bal[2, k:] = -w * np.cos(beta)
    return bal


def _basis(beta: np.ndarray, held: np.ndarray) -> np.ndarray:
    """(2k, q) map from the parameters to p = (u_1..u_k, v_1..v_k): two Cartesian
    components per free contact (``held`` NaN), one magnitude per contact whose angle is
    held at ``held`` (rad; 0: along the inward normal)."""
    k = beta.size
    cols = []
    for m in range(k):
        if np.isfinite(held[m]):
            c = np.zeros(2 * k)
            c[m], c[k + m] = np.cos(beta[m] + np.pi + held[m]), np.sin(beta[m] + np.pi + held[m])
            cols.append(c)
        else:
            for j in (m, k + m):
                c = np.zeros(2 * k)
                c[j] = 1.0
                cols.append(c)
    return np.array(cols).T


def _held_angles(beta, fixed, pv, grad, alpha_max) -> np.ndarray:
    """(k,) the angle each contact is held at in the next step (NaN: free): 0 for the
    ``fixed`` ones, the bound for those at it whose cost gradient ``grad`` (2k,) points
    past it (the bound is active), so that the step does not zig-zag along it."""
    f, al = _polar(beta, pv)
    held = np.where(fixed, 0.0, np.nan)
    ang = beta + np.pi + al
    outward = np.sign(al) * (-np.sin(ang) * grad[:beta.size] + np.cos(ang) * grad[beta.size:])
    active = ~fixed & (f > 0) & (np.abs(al) >= alpha_max - 1e-9) & (outward < 0)
    held[active] = np.sign(al[active]) * alpha_max
    return held


def _polar(beta: np.ndarray, pv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = beta.size
    u, v = pv[:k], pv[k:]
    f = np.hypot(u, v)
    alpha = np.angle(np.exp(1j * (np.arctan2(v, u) - beta - np.pi)))
    return f, np.where(f > 0, alpha, 0.0)


def _cartesian(beta: np.ndarray, f: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    ang = beta + np.pi + alpha
    return np.r_[f * np.cos(ang), f * np.sin(ang)]


class _Model:
    """offset + scale * fringe(p) at the fitted pixels, blurred where the optics are;
    ``tol``: a refit with this model also stops when an iteration lowers the cost by
    less than this (0: only on a relative change below 1e-6)."""

    def __init__(self, px: DiskPixels, tol: float = 0.0):
        self.px = px
        self.tol = float(tol)
        if px.blur is None:
            ex, ey = px.xs, px.ys
            self.op = None
        else:
            ex, ey = px.blur[4]
            self.op = blur_matrix(px.blur)
        self.ma, self.mb = flamant_geometry(ex, ey, float(px.radius_px), px.beta,
                                            float(px.radius_px) / 200.0)

    def _phase(self, pv: np.ndarray):
        a_s, b_s = self.ma @ pv, self.mb @ pv
        return a_s, b_s, np.maximum(np.hypot(a_s, b_s), 1e-12)

    def value(self, pv: np.ndarray) -> np.ndarray:
        """The fringe model (P,) at the fitted pixels (intensity scale 1, offset 0)."""
        s = np.sin(np.pi * self._phase(pv)[2])
        fr = s * s if self.px.dark else 1.0 - s * s
        return fr if self.op is None else self.op @ fr

    def jacobian(self, pv: np.ndarray) -> np.ndarray:
        """Its Jacobian (P, 2k) with respect to the Cartesian forces ``pv``."""
        a_s, b_s, ds = self._phase(pv)
        d = np.pi * np.sin(2.0 * np.pi * ds) / ds * (1.0 if self.px.dark else -1.0)
        jac = d[:, None] * (a_s[:, None] * self.ma + b_s[:, None] * self.mb)
        return jac if self.op is None else self.op @ jac

    def __call__(self, pv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.value(pv), self.jacobian(pv)


def _project(beta, fixed, pv, alpha_max):
    """Onto the admissible set: f >= 0, alpha = 0 for the ``fixed`` contacts (their
    normal component), |alpha| <= alpha_max for the others (onto the cone's edge)."""
    f, al = _polar(beta, pv)
    over = np.maximum(np.abs(al) - alpha_max, 0.0)
    f_free = np.where(over < np.pi / 2, f * np.cos(over), 0.0)
    f = np.where(fixed, np.maximum(f * np.cos(al), 0.0), f_free)
    al = np.where(fixed, 0.0, np.clip(al, -alpha_max, alpha_max))
    return _cartesian(beta, f, al)


def refit(px: DiskPixels, ft: np.ndarray, alpha: np.ndarray, intensity: tuple,
          fixed: np.ndarray, alpha_max: float, max_iter: int = 30,
          model: _Model | None = None) -> Fit:
    """Levenberg-Marquardt fit of one disk's contact forces from (``ft``, ``alpha``)
    with the angles of the contacts in ``fixed`` (k,) bool held at 0.

    ``intensity`` = (scale, offset, fitted): the model's intensity, refitted only where
    ``fitted``; ``model``: the disk's :class:`_Model` where the caller has it (built from
    ``px`` otherwise). Returns the :class:`Fit` (forces in reduced units, RSS over the
    pixels only; the balance rows enter the cost as in the solver)."""
    model = model if model is not None else _Model(px)
    beta = px.beta
    fixed = np.asarray(fixed, bool)
    scale, offset, own = float(intensity[0]), float(intensity[1]), bool(intensity[2])
    pv = _project(beta, fixed, _cartesian(beta, ft, np.where(fixed, 0.0, alpha)), alpha_max)
    bal_p = _balance(beta, px.balance_weight)
    npix = px.data.size

    def residual(pv, scale, offset):
        fr = model.value(pv)
        return np.r_[offset + scale * fr - px.data, bal_p @ pv], fr

    r, fr = residual(pv, scale, offset)
    cost, lam = float(r @ r), 1e-3
    for _ in range(max_iter):
        jp = scale * model.jacobian(pv)
        grad = jp.T @ r[:npix] + bal_p.T @ r[npix:]
        t = _basis(beta, _held_angles(beta, fixed, pv, grad, alpha_max))
        nq = t.shape[1]
        jq = np.zeros((r.size, nq + (2 if own else 0)))
        jq[:npix, :nq] = jp @ t
        jq[npix:, :nq] = bal_p @ t
        if own:
            jq[:npix, nq], jq[:npix, nq + 1] = fr, 1.0
        h, g = jq.T @ jq, jq.T @ r
        improved = False
        for _ in range(8):
            step = -np.linalg.solve(h + lam * np.diag(np.diag(h) + 1e-12), g)
            pv_new = _project(beta, fixed, pv + t @ step[:nq], alpha_max)
            s_new, o_new = (scale + step[nq], offset + step[nq + 1]) if own else \
                (scale, offset)
            r_new, fr_new = residual(pv_new, s_new, o_new)
            c_new = float(r_new @ r_new)
            if c_new < cost:
                rel = (cost - c_new) / max(cost, 1e-300)
                rel = 0.0 if cost - c_new < model.tol else rel
                pv, scale, offset, r, fr, cost = pv_new, s_new, o_new, r_new, fr_new, c_new
                lam = max(lam / 3.0, 1e-9)
                improved = True
                break
            lam *= 4.0
        if not improved or rel < 1e-6:
            break
    f, al = _polar(beta, pv)
    res = r[:px.data.size]
    return Fit(f, np.where(fixed, 0.0, al), scale, offset, float(res @ res), cost, res)


def correlation_area(residual: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> float:
    """Correlation area (px^2, at least 1) of residuals (P,) at grid ``rows``, ``cols``
    (P,), from their lag-1 autocorrelation ``rho`` along rows and columns: for a
    Gaussian correlation ``rho^(d^2)`` at lag ``d`` px the lattice sum is
    ``(sum_j rho^(j^2))^2`` over all integers ``j`` -- 1 for independent pixels, about
    ``2 pi l^2`` for a correlation length ``l`` px. The variance of the sum of ``P`` such
    residuals is ``P c sigma^2``."""
    if residual.size < 16:
        return 1.0
    r0 = residual - residual.mean()
    var = float(r0 @ r0) / r0.size
    if var <= 0:
        return 1.0
    grid = np.full((int(rows.max()) + 2, int(cols.max()) + 2), np.nan)
    grid[rows, cols] = r0
    pairs = np.r_[(grid[:, :-1] * grid[:, 1:]).ravel(), (grid[:-1] * grid[1:]).ravel()]
    pairs = pairs[np.isfinite(pairs)]
    if pairs.size < 8:
        return 1.0
    rho = float(np.clip(pairs.mean() / var, 0.0, 0.999))
    j = np.arange(1, 200, dtype=float)
    line = 1.0 + 2.0 * float(np.sum(rho ** (j * j)))
    return max(line * line, 1.0)


@dataclass(frozen=True)
class AngleTest:
    """Outcome of :func:`angle_test` for one disk: the chosen :class:`Fit`, the free
    one, which contacts have ``alpha`` set to 0 (k,) bool, the free fit's residual
    variance per pixel and correlation area, and the final test statistic and its
    threshold."""

    fit: Fit
    free: Fit
    zeroed: np.ndarray
    sigma2: float
    corr_area: float
    statistic: float
    threshold: float


def _quadratic(px: DiskPixels, model: _Model, free: Fit, own: bool) -> QuadraticCost:
    """The :class:`~.angle_screen.QuadraticCost` of the disk at its free fit."""
    pv = _cartesian(px.beta, free.ft, free.alpha)
    fr = model.value(pv)
    extra = np.c_[fr, np.ones_like(fr)] if own else None
    return QuadraticCost(pv, free.scale * model.jacobian(pv), extra,
                         _balance(px.beta, px.balance_weight), px.beta)


def _start(free: Fit, quad: QuadraticCost | None, held: np.ndarray, fallback: Fit,
           intensity: tuple) -> tuple:
    """(ft, alpha, intensity) to start the refit with the angles of ``held`` at 0: the
    quadratic model's minimiser where screened, else ``fallback``'s solution."""
    if quad is None:
        return fallback.ft, fallback.alpha, intensity
    step = quad.increase(held)[1]
    k = free.ft.size
    ft, al = _polar(quad.beta, _cartesian(quad.beta, free.ft, free.alpha) + step[:2 * k])
    if intensity[2]:
        intensity = (free.scale + step[2 * k], free.offset + step[2 * k + 1], True)
    return ft, al, intensity


def angle_test(px: DiskPixels, ft: np.ndarray, alpha: np.ndarray, intensity: tuple,
                grid: tuple, settings: tuple) -> AngleTest:
    """The likelihood-ratio test of ``alpha = 0`` for the contacts of one fitted disk.

    ``ft``, ``alpha`` (k,): the solver's fit; ``intensity`` (scale, offset, fitted);
    ``grid`` = (rows, cols) of the fitted pixels on the disk's grid (for
    :func:`correlation_area`); ``settings`` = (level, alpha_max, noise, wald_t[, screen]):
    significance level, the angle bound, the pixel noise floor, the Wald statistics
    ``|f_t| / sem(f_t)`` (k,) that order the contacts, and the screen factor
    (:mod:`.angle_screen`; default 0: every hypothesis refitted): a hypothesis whose
    quadratic statistic exceeds ``screen`` x its threshold is rejected without a refit,
    and the others' refits start from the quadratic model's minimiser.
    """
    level, alpha_max, noise, wald = settings[:4]
    screen = float(settings[4]) if len(settings) > 4 else 0.0
    k = px.beta.size
    model = _Model(px)
    dof = max(px.data.size - 2 * k - (2 if intensity[2] else 0), 1)
    if screen > 0:  # the free refit's tolerance from the solver's residual variance
        start = refit(px, ft, alpha, intensity, np.zeros(k, bool), alpha_max, 0, model)
        model.tol = TOLERANCE * max(start.rss / dof, float(noise) ** 2)
    free = refit(px, ft, alpha, intensity, np.zeros(k, bool), alpha_max, model=model)
    sigma2 = max(free.rss / dof, float(noise) ** 2, 1e-18)
    c = correlation_area(free.residual, *grid)
    fixed = free.ft <= 0  # no force: no angle to test
    best = AngleTest(free, free, fixed.copy(), sigma2, c, 0.0, 0.0)
    n_test = int((~fixed).sum())
    if n_test == 0:
        return best
    quad = _quadratic(px, model, free, intensity[2]) if screen > 0 else None
    model.tol = TOLERANCE * sigma2 if screen > 0 else 0.0
    noforce = fixed.copy()

    def approx(held: np.ndarray) -> float:  # the quadratic statistic (0: no screen)
        return 0.0 if quad is None else quad.increase(held & ~noforce)[0] / (sigma2 * c)

    def held_fit(held: np.ndarray, fallback: Fit) -> Fit:
        f0, a0, inten = _start(free, quad, held & ~noforce, fallback, intensity)
        return refit(px, f0, a0, inten, held, alpha_max, model=model)

    # every angle at once first: where none is determined, one refit decides
    thr = float(chi2.ppf(1.0 - level, n_test))
    if screen <= 0 or approx(np.ones(k, bool)) <= screen * thr:
        fit = held_fit(np.ones(k, bool), free)
        stat = max(fit.cost - free.cost, 0.0) / (sigma2 * c)
        if stat <= thr:
            return AngleTest(fit, free, np.ones(k, bool), sigma2, c, stat, thr)
    # backward elimination: each step holds at 0 the angle whose hold costs least
    tested = 0
    while True:
        thr = float(chi2.ppf(1.0 - level, tested + 1))
        fit, trial = _cheapest_hold(fixed, wald, approx, held_fit,
                                    (best.fit, free.cost, sigma2 * c, screen, thr))
        if fit is None:
            return best
        stat = max(fit.cost - free.cost, 0.0) / (sigma2 * c)
        if stat > thr:
            return best
        fixed, tested = trial, tested + 1
        best = AngleTest(fit, free, fixed.copy(), sigma2, c, stat, thr)


def _cheapest_hold(fixed, wald, approx, held_fit, ctx) -> tuple:
    """One step of the backward elimination: the refit (and its held set) of the
    contact not yet ``fixed`` whose angle held at 0 costs least, (None, None) where none
    is left. ``ctx`` = (current fit, free cost, cost per unit of statistic, screen,
    threshold): with a screen only the contacts whose quadratic statistic ``approx`` is
    at most ``screen`` x the threshold are refitted, in its order, until it exceeds
    ``screen`` x the least refitted statistic."""
    current, free_cost, unit, screen, thr = ctx
    trials = []
    for m in np.argsort(np.nan_to_num(np.asarray(wald, float), nan=0.0)):
        if not fixed[m]:
            trial = fixed.copy()
            trial[m] = True
            trials.append((approx(trial) if screen > 0 else 0.0, trial))
    if screen > 0:
        trials = sorted((t for t in trials if t[0] <= screen * thr), key=lambda t: t[0])
    best, best_trial = None, None
    for a, trial in trials:
        if screen > 0 and best is not None and a > screen * (best.cost - free_cost) / unit:
            break
        fit = held_fit(trial, current)
        if best is None or fit.cost < best.cost:
            best, best_trial = fit, trial
    return best, best_trial
