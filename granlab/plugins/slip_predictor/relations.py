"""Empirical slip relations v_slip(MAE): pure kernels (arrays in, numbers out, no I/O).

Three forms, each a straight line ``y = a + c x`` fitted by ordinary least squares in
its own transformed coordinates, with Gaussian scatter of constant variance in ``y``:

========== ====================== ===================== ==================
form       relation               x                     y
========== ====================== ===================== ==================
``semilog`` v = a + c ln(MAE)     ln(MAE)               v  (m/s)
``exp``     ln v = a + c MAE      MAE                   ln(v / (1 m/s))
``loglog``  ln v = a + c ln(MAE)  ln(MAE)               ln(v / (1 m/s))
========== ====================== ===================== ==================

``semilog`` is the paper's "logarithmic-like" relation (v_slip linear in log MAE,
Fig. 6b); ``exp`` is the other semi-log reading (log v linear in MAE); ``loglog`` is a
power law v = e^a MAE^c. The forms are compared on the same data — the likelihood of
the measured v, so the ln v forms carry the Jacobian term −Σ ln v_i — by AIC and by the
small-sample AICc = AIC + 2k(k+1)/(n−k−1), k = 3 (a, c, σ). With equal k the ranking by
AIC and AICc is the same; AICc matters when comparing with predictors of other k.

Prediction intervals are the OLS ones in ``y``:
ŷ ± t_{n−2,(1+level)/2} · s · √(1 + 1/n + (x₀ − x̄)²/Sxx), s² = RSS/(n−2), mapped back to
v (for the ln v forms the point prediction exp(ŷ) is the median of v).

**Measurement uncertainties** (``v_sem``, ``mae_sem`` given): each wall's variance in
``y`` is σ_int² + σ_y,i² + c² σ_x,i² — an intrinsic scatter σ_int (fitted, by maximum
likelihood) plus the wall's own measurement variance, its MAE error carried through the
slope (effective variance); σ_y = v_sem (semilog) or v_sem/v (ln v forms), σ_x =
mae_sem/MAE (ln MAE) or mae_sem (MAE). a, c are then the weighted least-squares line,
their covariance (XᵀWX)⁻¹, and the prediction variance σ_int² n/(n−2) + the line's
variance at x₀ (+ c² σ_x0² when the predicted wall has an MAE error). Without
uncertainties the fit is the OLS one above, exactly. k = 3 in both cases.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import optimize, stats

FORMS = ("semilog", "exp", "loglog")
N_PARAMS = 3  # a, c, sigma


def _x(form: str, mae: np.ndarray) -> np.ndarray:
    return np.asarray(mae, float) if form == "exp" else np.log(np.asarray(mae, float))


def _y(form: str, v: np.ndarray) -> np.ndarray:
    return np.asarray(v, float) if form == "semilog" else np.log(np.asarray(v, float))


def form_applicable(form: str, mae: np.ndarray, v: np.ndarray) -> str | None:
    """None if ``form`` can be fitted to (mae, v); else the reason it cannot."""
    if form not in FORMS:
        return f"unknown form {form!r} (known: {', '.join(FORMS)})"
    if form != "exp" and np.any(np.asarray(mae) <= 0):
        return "needs MAE > 0 (ln MAE)"
    if form != "semilog" and np.any(np.asarray(v) <= 0):
        return "needs v_slip > 0 (ln v)"
    return None


@dataclass(frozen=True)
class LineFit:
    """An OLS line of one form, with what its intervals need.

    ``a``, ``c`` and their standard errors are in the form's own coordinates
    (see the module table); ``sigma`` is the ML scatter √(RSS/n) and ``s`` the unbiased
    √(RSS/(n−2)); ``loglik_v`` the Gaussian log-likelihood of the measured v (Jacobian
    included for the ln v forms); ``aic``/``aicc`` from it with k = 3.
    """

    form: str
    n: int
    a: float
    c: float
    a_se: float
    c_se: float
    s: float
    sigma: float
    rss: float
    x_mean: float
    sxx: float
    loglik_v: float
    aic: float
    aicc: float
    #: weighted fit only (NaN/0 for OLS): intrinsic scatter, parameter covariance
    sigma_int: float = float("nan")
    cov_aa: float = float("nan")
    cov_ac: float = float("nan")
    cov_cc: float = float("nan")
    weighted: bool = False

    def as_dict(self) -> dict[str, float | int | str]:
        return asdict(self)


def fit_line(form: str, mae: np.ndarray, v: np.ndarray, v_sem: np.ndarray | None = None,
             mae_sem: np.ndarray | None = None) -> LineFit:
    """Fit one form to ``n`` walls.

    Parameters
    ----------
    form : {"semilog", "exp", "loglog"}
    mae : (n,) array, dimensionless
        Excess fluctuation of each wall.
    v : (n,) array, m/s
        Measured slip of each wall.
    v_sem, mae_sem : (n,) arrays or None
        Standard errors of v (m/s) and MAE; NaN or None: none known. With any positive
        one (and n ≥ 3), the weighted fit with intrinsic scatter of the module notes.

    Raises
    ------
    ValueError
        with fewer than 2 points, a form that does not apply, or all MAE equal. With
        exactly 2 points the line is exact: ``s``, ``sigma`` and ``loglik_v`` are NaN,
        ``aic``/``aicc`` infinite, and :func:`predict_line` gives no interval (NaN).
    """
    mae = np.asarray(mae, float)
    v = np.asarray(v, float)
    reason = form_applicable(form, mae, v)
    if reason:
        raise ValueError(f"form {form}: {reason}")
    n = mae.size
    if n < 2:
        raise ValueError(f"form {form}: needs at least 2 walls, got {n}")
    x, y = _x(form, mae), _y(form, v)
    sy, sx = _errors(form, mae, v, v_sem, mae_sem)
    if n > 2 and (np.any(sy > 0) or np.any(sx > 0)):
        return _fit_weighted(form, x, y, sy, sx, v)
    xm = float(x.mean())
    sxx = float(np.sum((x - xm) ** 2))
    if sxx <= 0:
        raise ValueError(f"form {form}: all walls have the same MAE")
    c = float(np.sum((x - xm) * (y - y.mean())) / sxx)
    a = float(y.mean() - c * xm)
    rss = float(np.sum((y - a - c * x) ** 2))
    k = N_PARAMS
    if n == 2:  # the line through two walls: no scatter estimate, no interval, no AIC
        s = sigma = loglik = float("nan")
        aic = aicc = float("inf")
    else:
        rss = max(rss, 1e-300 * max(1.0, float(np.sum(y**2))))
        s = float(np.sqrt(rss / (n - 2)))
        sigma = float(np.sqrt(rss / n))
        loglik = -0.5 * n * (np.log(2 * np.pi * sigma**2) + 1.0)
        if form != "semilog":
            loglik -= float(np.sum(np.log(v)))  # density of v from that of ln v
        aic = 2 * k - 2 * loglik
        aicc = aic + 2 * k * (k + 1) / (n - k - 1) if n - k - 1 > 0 else float("inf")
    return LineFit(
        form=form, n=n, a=a, c=c,
        a_se=float(s * np.sqrt(1.0 / n + xm**2 / sxx)), c_se=float(s / np.sqrt(sxx)),
        s=s, sigma=sigma, rss=rss, x_mean=xm, sxx=sxx,
        loglik_v=float(loglik), aic=float(aic), aicc=float(aicc),
    )


def _errors(form: str, mae: np.ndarray, v: np.ndarray, v_sem, mae_sem
            ) -> tuple[np.ndarray, np.ndarray]:
    """Standard errors in the form's own y and x (0 where unknown)."""
    def clean(e):
        if e is None:
            return np.zeros(mae.size)
        e = np.asarray(e, float)
        return np.where(np.isfinite(e) & (e > 0), e, 0.0)

    sy, sx = clean(v_sem), clean(mae_sem)
    with np.errstate(divide="ignore", invalid="ignore"):  # a wall with MAE 0: NaN, no warning
        if form != "semilog":
            sy = sy / v
        if form != "exp":
            sx = sx / mae
    return sy, sx


def _wls(x, y, var):
    """Weighted line: a, c and their covariance (XᵀWX)⁻¹."""
    w = 1.0 / var
    X = np.stack([np.ones_like(x), x], axis=1)
    m = X.T @ (X * w[:, None])
    cov = np.linalg.inv(m)
    a, c = cov @ (X.T @ (w * y))
    return float(a), float(c), cov


def _fit_weighted(form, x, y, sy, sx, v) -> LineFit:
    """ML fit of a line with per-wall errors and an intrinsic scatter (k = 3)."""
    n = x.size
    scale = float(np.std(y)) or 1.0

    def solve(log_sig):
        s_int2 = np.exp(2 * log_sig)
        c = 0.0
        for _ in range(8):  # effective variance: the x errors enter through the slope
            var = s_int2 + sy**2 + c**2 * sx**2
            a, c_new, cov = _wls(x, y, var)
            if abs(c_new - c) <= 1e-10 * (1 + abs(c)):
                c = c_new
                break
            c = c_new
        var = s_int2 + sy**2 + c**2 * sx**2
        r = y - a - c * x
        nll = 0.5 * float(np.sum(np.log(2 * np.pi * var) + r**2 / var))
        return nll, a, c, cov, var, r

    lo, hi = np.log(1e-6 * scale), np.log(10 * scale)
    res = optimize.minimize_scalar(lambda t: solve(t)[0], bounds=(lo, hi), method="bounded",
                                   options={"xatol": 1e-6})
    nll, a, c, cov, var, r = solve(res.x)
    loglik = -nll
    if form != "semilog":
        loglik -= float(np.sum(np.log(v)))
    k = N_PARAMS
    aic = 2 * k - 2 * loglik
    aicc = aic + 2 * k * (k + 1) / (n - k - 1) if n - k - 1 > 0 else float("inf")
    sig_int = float(np.exp(res.x))
    xm = float(np.sum(x / var) / np.sum(1 / var))
    return LineFit(
        form=form, n=n, a=a, c=c, a_se=float(np.sqrt(cov[0, 0])), c_se=float(np.sqrt(cov[1, 1])),
        s=float(sig_int * np.sqrt(n / (n - 2))), sigma=sig_int, rss=float(np.sum(r**2)),
        x_mean=xm, sxx=float(np.sum((x - xm) ** 2)), loglik_v=float(loglik), aic=float(aic),
        aicc=float(aicc), sigma_int=sig_int, cov_aa=float(cov[0, 0]), cov_ac=float(cov[0, 1]),
        cov_cc=float(cov[1, 1]), weighted=True,
    )


def akaike_weights(scores: np.ndarray) -> np.ndarray:
    """exp(−Δ/2) normalised; Δ = score − min over finite scores (inf → weight 0)."""
    scores = np.asarray(scores, float)
    finite = np.isfinite(scores)
    w = np.zeros_like(scores)
    if finite.any():
        d = scores[finite] - scores[finite].min()
        e = np.exp(-0.5 * d)
        w[finite] = e / e.sum()
    return w


def predict_line(fit: LineFit, mae: np.ndarray, level: float = 0.9,
                 mae_sem: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point prediction and prediction interval of v (m/s) at ``mae``.

    ``mae_sem`` (optional, same shape): the predicted walls' MAE errors, which widen the
    interval by c² σ_x² in ``y``.

    Returns
    -------
    v, lo, hi : (m,) arrays, m/s
        For ``semilog`` the interval is symmetric in v and may reach below zero (the
        caller decides what a non-positive slip means); for the ln v forms, v is the
        median exp(ŷ) and the interval is exp of the interval in ln v.
    """
    mae = np.asarray(mae, float)
    x = _x(fit.form, mae) if fit.form == "exp" else np.log(np.where(mae > 0, mae, np.nan))
    yhat = fit.a + fit.c * x
    t = stats.t.ppf(0.5 * (1.0 + level), fit.n - 2) if fit.n > 2 else float("nan")
    if fit.weighted:
        var = fit.s**2 + fit.cov_aa + 2 * x * fit.cov_ac + x**2 * fit.cov_cc
    else:
        var = fit.s**2 * (1.0 + 1.0 / fit.n + (x - fit.x_mean) ** 2 / fit.sxx)
    if mae_sem is not None:
        _, sx = _errors(fit.form, mae, np.ones_like(mae), None, mae_sem)
        var = var + fit.c**2 * sx**2
    half = t * np.sqrt(var)
    lo, hi = yhat - half, yhat + half
    if fit.form == "semilog":
        return yhat, lo, hi
    return np.exp(yhat), np.exp(lo), np.exp(hi)


def slope_identified(fit: LineFit, level: float = 0.9) -> bool:
    """Whether the slope differs from zero at ``level`` (two-sided t test, n − 2 degrees of
    freedom): |c| > t_{n−2,(1+level)/2} · se(c). False with n ≤ 2 walls (the line passes
    through both points, its slope has no error estimate) or an undefined error: the
    relation then predicts by extrapolating a slope the data do not determine."""
    se = math.sqrt(fit.cov_cc) if fit.weighted and fit.cov_cc >= 0 else fit.c_se
    if fit.n <= 2 or not (math.isfinite(se) and se > 0 and math.isfinite(fit.c)):
        return False
    return abs(fit.c) > stats.t.ppf(0.5 * (1.0 + level), fit.n - 2) * se


def line_from_dict(d: dict) -> LineFit:
    """Rebuild a :class:`LineFit` from :meth:`LineFit.as_dict` (e.g. read from JSON)."""
    fields = LineFit.__dataclass_fields__
    return LineFit(**{k: (float("nan") if d[k] is None else d[k]) if k != "weighted"
                      else bool(d[k]) for k in fields if k in d})
