"""Levenberg–Marquardt on the Cartesian force components of one disk (numba).

The Flamant stress of a disk is *linear* in the Cartesian components of its contact
forces: with ``u_m = ft_m cos(beta_m + pi + alpha_m)`` and
``v_m = ft_m sin(beta_m + pi + alpha_m)`` (reduced forces, see
:mod:`granlab.plugins.force_solver.solver`), the two stress combinations that set the
optical phase are ``A = sxx - syy = MA p`` and ``B = 2 sxy = MB p`` with
``p = (u_1..u_k, v_1..v_k)`` and per-pixel geometry matrices ``MA``, ``MB`` of shape
(n, 2k) that depend only on the pixel grid and the rim angles ``beta``. They are
computed once per call, so that every model evaluation is two small mat-vecs and the
Jacobian is ``dI/dp = pi sin(2 pi |S|) / |S| (A MA + B MB)``. Force and torque balance
are linear in ``p`` too. The bounds ``ft >= 0``, ``|alpha| <= alpha_max`` become a
projection onto a convex cone per contact.

Same objective as the polar formulation: masked pixel residuals of
``offset + scale * fringe`` (scale and offset refitted in closed form at every trial,
as in :func:`intensity_fit`) plus three balance rows of
weight ``wb``.
"""

from __future__ import annotations

import numba as nb
import numpy as np

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache
from granlab.core.imaging.photoelastic import flamant_geometry, sin_pi
from granlab.plugins.force_solver.kernel_types import Blur, Fit, Problem, State
from granlab.plugins.force_solver.lean_numpy import solve


@nb.njit(cache=True)
def intensity_fit(fr, data, fit_intensity, a0, b0):
    """Least-squares scale, offset of ``data ~ offset + scale * fr``, the scale kept
    within [0.8, 1.25] of the data's own estimate ``a0`` (``a0, b0`` if not fitted)."""
    if not fit_intensity:
        return a0, b0
    n = fr.size
    sx = fr.sum()
    sy = data.sum()
    sxx = (fr * fr).sum()
    sxy = (fr * data).sum()
    den = n * sxx - sx * sx
    if den <= 1e-12 * n * n:
        return a0, (sy - a0 * sx) / n
    a = (n * sxy - sx * sy) / den
    a = min(max(a, 0.8 * a0), 1.25 * a0)
    b = (sy - a * sx) / n
    return a, b


@nb.njit(cache=True)
def geometry(xs, ys, radius, beta):
    """Geometry matrices (MA, MB) of the kernel (rho clipped at R/200), each (n, 2k)."""
    return flamant_geometry(xs, ys, radius, beta, radius / 200.0)


@nb.njit(cache=True, fastmath=True)
def fringe(ma, mb, pv, dark):
    """Reduced fringe intensity (n,) and the stress combinations A, B at ``pv``."""
    a_s = ma @ pv
    b_s = mb @ pv
    ds = np.sqrt(a_s * a_s + b_s * b_s)
    s = np.empty(ds.size)
    for p in range(ds.size):
        s[p] = sin_pi(ds[p])
    fr = s * s if dark else 1.0 - s * s
    return fr, a_s, b_s, ds


@nb.njit(cache=True)
def to_cartesian(beta, ft, alpha):
    k = beta.size
    pv = np.empty(2 * k)
    for m in range(k):
        ang = beta[m] + np.pi + alpha[m]
        pv[m] = ft[m] * np.cos(ang)
        pv[k + m] = ft[m] * np.sin(ang)
    return pv


@nb.njit(cache=True)
def to_polar(beta, pv):
    k = beta.size
    ft = np.empty(k)
    al = np.empty(k)
    for m in range(k):
        u = pv[m]
        v = pv[k + m]
        ft[m] = np.sqrt(u * u + v * v)
        # angle from the inward normal, in (-pi, pi]
        nx = -np.cos(beta[m])
        ny = -np.sin(beta[m])
        al[m] = np.arctan2(nx * v - ny * u, nx * u + ny * v) if ft[m] > 0.0 else 0.0
    return ft, al


@nb.njit(cache=True)
def project(beta, pv, amax):
    """Project every contact's force onto the cone ``|alpha| <= amax`` (in place)."""
    k = beta.size
    ca = np.cos(amax)
    sa = np.sin(amax)
    for m in range(k):
        nx = -np.cos(beta[m])
        ny = -np.sin(beta[m])
        u = pv[m]
        v = pv[k + m]
        pn = nx * u + ny * v  # normal (inward) component
        pt = nx * v - ny * u  # tangential component (CCW)
        if abs(pt) * ca <= pn * sa:
            continue
        sg = 1.0 if pt >= 0.0 else -1.0
        s = pn * ca + abs(pt) * sa  # component along the cone's edge
        if s <= 0.0:
            pv[m] = 0.0
            pv[k + m] = 0.0
        else:
            en = s * ca
            et = sg * s * sa
            pv[m] = en * nx - et * ny
            pv[k + m] = en * ny + et * nx


@nb.njit(cache=True)
def balance_rows(beta, wb):
    """(3, 2k) matrix of the weighted balance residuals (Fx, Fy, torque/R) in ``p``."""
    k = beta.size
    out = np.zeros((3, 2 * k))
    for m in range(k):
        out[0, m] = wb
        out[1, k + m] = wb
        out[2, m] = wb * np.sin(beta[m])
        out[2, k + m] = -wb * np.cos(beta[m])
    return out


@nb.njit(cache=True)
def cost_at(prob, pv):
    """(cost, scale, offset, pixel sum of squares) of the unblurred ``prob`` at ``pv``."""
    fr, _, _, _ = fringe(prob.ma, prob.mb, pv, prob.dark)
    a, b = intensity_fit(fr, prob.data, prob.fit_int, prob.a0, prob.b0)
    r = b + a * fr - prob.data
    ss = (r * r).sum()
    rb = prob.bal @ pv
    return ss + (rb * rb).sum(), a, b, ss


@nb.njit(cache=True, fastmath=True)
def _normal_equations(prob, pv, a, b):
    """Gauss–Newton Hessian and gradient over (p, scale, offset) of the unblurred
    ``prob`` at ``pv`` with intensity scale ``a`` and offset ``b``."""
    ma = prob.ma
    mb = prob.mb
    data = prob.data
    dark = prob.dark
    fit_int = prob.fit_int
    n = data.size
    k2 = pv.size
    npar = k2 + 2
    fr, a_s, b_s, ds = fringe(ma, mb, pv, dark)
    jt = np.empty((npar, n))
    res = np.empty(n)
    for p in range(n):
        res[p] = b + a * fr[p] - data[p]
        d = np.pi * sin_pi(2.0 * ds[p]) / max(ds[p], 1e-12)
        if not dark:
            d = -d
        ca = a * d * a_s[p]
        cb = a * d * b_s[p]
        for c in range(k2):
            jt[c, p] = ca * ma[p, c] + cb * mb[p, c]
        jt[k2, p] = fr[p] if fit_int else 0.0
        jt[k2 + 1, p] = 1.0 if fit_int else 0.0
    h = jt @ jt.T
    g = jt @ res
    _add_balance(h, g, prob.bal, pv)
    return h, g


@nb.njit(cache=True)
def _add_balance(h, g, bal, pv):
    """Add the balance rows' Gauss–Newton terms ``bal.T @ bal`` and ``bal.T @ (bal @
    pv)`` to the leading (2k, 2k) block of ``h`` and the first 2k entries of ``g`` (in
    place; loops rather than slice arithmetic, which costs numba more to compile)."""
    k2 = pv.size
    bb = bal.T @ bal
    gb = bal.T @ (bal @ pv)
    for i in range(k2):
        g[i] += gb[i]
        for j in range(k2):
            h[i, j] += bb[i, j]


@nb.njit(cache=True)
def problem(xs, ys, d, data, fit_int, cfg):
    """The unblurred :class:`Problem` of disk ``d`` (rim angles, balance weight,
    intensity) on the pixels ``xs, ys`` with ``data``; angle bound and tolerance from the
    settings ``cfg``."""
    ma, mb = geometry(xs, ys, d.radius, d.beta)
    return Problem(ma, mb, balance_rows(d.beta, d.wb), data, d.beta, _no_blur(), cfg.dark,
                   fit_int, cfg.alpha_max, cfg.tol, d.scale, d.offset)


@nb.njit(cache=True, inline="always")  # inlined into its callers: see docs/cluster.md
def lm_cartesian(d, ft, alpha, fit_int, max_iter, cfg):
    """Levenberg–Marquardt on disk ``d`` (:class:`Disk`) from (ft, alpha), the intensity
    refitted when ``fit_int``; returns a :class:`Fit` (cost and pixel ss absolute)."""
    prob = problem(d.xs, d.ys, d, d.data, fit_int, cfg)
    st, it, conv = _lm_loop(prob, to_cartesian(d.beta, ft, alpha), max_iter)
    ft_o, al_o = to_polar(d.beta, st.pv)
    return Fit(ft_o, al_o, st.scale, st.offset, st.cost, st.ss, it, conv)


@nb.njit(cache=True)
def _lm_loop(prob, pv, max_iter):
    """The unblurred LM iterations of ``prob`` from ``pv`` (projected first): (final
    :class:`State`, iterations, converged)."""
    pv = pv.copy()
    project(prob.beta, pv, prob.amax)
    cost, a, b, ss = cost_at(prob, pv)
    st = State(pv, cost, a, b, ss)
    lam = 1e-3
    it = 0
    conv = False
    while it < max_iter:
        it += 1
        h, g = _normal_equations(prob, st.pv, st.scale, st.offset)
        st, lam, improved, conv = _damped_step(prob, h, g, st, lam)
        if not improved:
            conv = True
            break
        if conv:
            break
    return st, it, conv


# ---------------------------------------------------------------------------
# The optics blur (a Gaussian of the image, as in
# :func:`granlab.core.imaging.photoelastic.disk_model`). Blur is linear, so the model
# image is the blurred fringe of every pixel inside the disk ("eval" pixels) and the
# Jacobian columns are blurred the same way; the result is gathered at the fitted pixels.
# ---------------------------------------------------------------------------


@nb.njit(cache=True)
def gauss_taps(sigma_px):
    """Normalised 1-D Gaussian taps of standard deviation ``sigma_px`` (px), radius
    ``int(3 sigma + 0.5)`` (the kernel's ``truncate = 3``)."""
    rad = int(3.0 * sigma_px + 0.5)
    taps = np.empty(2 * rad + 1)
    for j in range(-rad, rad + 1):
        taps[j + rad] = np.exp(-0.5 * (j / sigma_px) ** 2)
    return taps / taps.sum()


@nb.njit(cache=True, fastmath=True)
def blur_gather(vals, erow, ecol, frow, fcol, ngrid, taps):
    """Separable Gaussian blur of values on the disk's pixel grid, zero elsewhere.

    ``vals`` (n_e, c) at the eval pixels (grid row ``erow``, column ``ecol``, of a square
    grid of side ``ngrid``); returns (n_f, c), the blurred values at the fitted pixels
    (``frow``, ``fcol``)."""
    rad = (taps.size - 1) // 2
    side = ngrid + 2 * rad
    nc = vals.shape[1]
    tmp = np.zeros((side * side, nc))
    for p in range(erow.size):  # horizontal pass, scattered from the eval pixels
        base = (erow[p] + rad) * side + ecol[p]
        for j in range(taps.size):
            w = taps[j]
            q = base + j
            for c in range(nc):
                tmp[q, c] += w * vals[p, c]
    out = np.zeros((frow.size, nc))
    for p in range(frow.size):  # vertical pass, gathered at the fitted pixels
        base = frow[p] * side + fcol[p] + rad
        for j in range(taps.size):
            w = taps[j]
            q = base + j * side
            for c in range(nc):
                out[p, c] += w * tmp[q, c]
    return out


@nb.njit(cache=True, fastmath=True)
def _blur_values(ma, mb, pv, dark, nc):
    """The fringe at ``pv`` on the eval pixels of ``ma, mb`` (column 0) and, for
    ``nc`` > 1, its derivatives in ``p`` (columns 1..2k): (n_e, nc)."""
    fr, a_s, b_s, ds = fringe(ma, mb, pv, dark)
    k2 = pv.size
    vals = np.empty((fr.size, nc))
    for p in range(fr.size):
        vals[p, 0] = fr[p]
        if nc > 1:
            d = np.pi * sin_pi(2.0 * ds[p]) / max(ds[p], 1e-12)
            if not dark:
                d = -d
            ca = d * a_s[p]
            cb = d * b_s[p]
            for c in range(k2):
                vals[p, c + 1] = ca * ma[p, c] + cb * mb[p, c]
    return vals


@nb.njit(cache=True)
def blurred_fringe(ma, mb, pv, dark, blur):
    """Blurred reduced fringe (n_f,) at the fitted pixels of ``blur`` (:class:`Blur`);
    ``ma, mb`` on its eval pixels."""
    vals = _blur_values(ma, mb, pv, dark, np.int64(1))
    out = blur_gather(vals, blur.erow, blur.ecol, blur.frow, blur.fcol, blur.ngrid,
                      blur.taps)
    return out[:, 0].copy()


@nb.njit(cache=True)
def _blurred_model(ma, mb, pv, dark, blur):
    """Blurred reduced fringe at the fitted pixels, and its Jacobian (n_f, 2k) in ``p``
    (``blur`` a :class:`Blur`; ``ma, mb`` on its eval pixels)."""
    vals = _blur_values(ma, mb, pv, dark, np.int64(pv.size + 1))
    out = blur_gather(vals, blur.erow, blur.ecol, blur.frow, blur.fcol, blur.ngrid,
                      blur.taps)
    return out[:, 0].copy(), out[:, 1:]


@nb.njit(cache=True)
def blurred_cost(prob, pv):
    """(cost, scale, offset, pixel sum of squares) of the blurred ``prob`` at ``pv``."""
    fr = blurred_fringe(prob.ma, prob.mb, pv, prob.dark, prob.blur)
    a, b = intensity_fit(fr, prob.data, prob.fit_int, prob.a0, prob.b0)
    r = b + a * fr - prob.data
    ss = (r * r).sum()
    rb = prob.bal @ pv
    return ss + (rb * rb).sum(), a, b, ss


@nb.njit(cache=True)
def _no_blur():
    """The :class:`Blur` meaning "no blur" (empty taps)."""
    z = np.zeros(0, np.int64)
    return Blur(z, z, z, z, np.int64(0), np.zeros(0))


# an LM step holds a contact on its cone's boundary by adding this multiple of the largest
# diagonal entry of the damped normal equations to its outward direction
_HOLD_PENALTY = 1e8
# a contact this close to its cone's edge (relative to its force) counts as on it
_ON_EDGE = 1e-9


@nb.njit(cache=True)
def _hold_edge(hd, m, k, nx, ny, sg, ca, sa, pen):
    """Add ``pen`` times the outer product of the edge normal of contact ``m``'s cone
    (side ``sg`` of the inward normal ``nx, ny``; edge at angle ``amax``, cosine ``ca``,
    sine ``sa``) to ``hd``: a step then moves that contact along its edge only."""
    wx = -sg * sa * nx - ca * ny
    wy = -sg * sa * ny + ca * nx
    hd[m, m] += pen * wx * wx
    hd[m, k + m] += pen * wx * wy
    hd[k + m, m] += pen * wx * wy
    hd[k + m, k + m] += pen * wy * wy


@nb.njit(cache=True)
def _hold_active(beta, pv, step, amax, hd):
    """The active constraints of one damped LM step (``hd`` changed in place; returns
    whether any is held, and the step must then be solved again).

    A contact on the boundary of its cone (f >= 0, |alpha| <= ``amax``) whose step
    ``step`` would leave the cone is held on it: on an edge it moves along that edge only;
    at the apex (f = 0) it stays there, or moves along the edge its step points to. The
    other contacts' steps are then solved with that constraint, instead of being
    computed for a move the projection (:func:`project`) undoes: without it, fits with a
    contact at f = 0 or at the angle bound crept towards their optimum over tens of
    iterations."""
    k = beta.size
    ca = np.cos(amax)
    sa = np.sin(amax)
    top = 0.0
    for c in range(2 * k):
        top = max(top, hd[c, c])
    pen = _HOLD_PENALTY * max(top, 1e-300)
    held = False
    for m in range(k):
        nx = -np.cos(beta[m])
        ny = -np.sin(beta[m])
        u = pv[m]
        v = pv[k + m]
        qu = u + step[m]
        qv = v + step[k + m]
        qn = nx * qu + ny * qv
        qt = nx * qv - ny * qu
        if abs(qt) * ca <= qn * sa:
            continue  # the step stays inside the cone
        f = np.sqrt(u * u + v * v)
        pn = nx * u + ny * v
        pt = nx * v - ny * u
        if f <= 0.0:  # at the apex: stay, or move along the edge the step points to
            if qn * ca + abs(qt) * sa <= 0.0:
                hd[m, m] += pen
                hd[k + m, k + m] += pen
            else:
                _hold_edge(hd, m, k, nx, ny, 1.0 if qt >= 0.0 else -1.0, ca, sa, pen)
            held = True
        elif abs(pt) * ca >= pn * sa - _ON_EDGE * f:  # on an edge
            _hold_edge(hd, m, k, nx, ny, 1.0 if pt >= 0.0 else -1.0, ca, sa, pen)
            held = True
    return held


@nb.njit(cache=True)
def _damped_step(prob, h, g, st, lam):
    """One Levenberg–Marquardt step of :func:`lm_cartesian` / :func:`lm_blurred` from the
    :class:`State` ``st``: up to 8 damping levels of the normal equations ``h, g`` until
    the cost falls (projected onto f >= 0, |alpha| <= amax). Returns (new state, lam,
    improved, converged); ``st`` unchanged with ``improved`` False when no level helps.
    ``prob.blur`` with empty taps (:func:`_no_blur`) = the unblurred model."""
    k2 = st.pv.size
    n = prob.data.size
    blurred = prob.blur.taps.size > 0
    for _ in range(8):
        hd = h.copy()
        for c in range(k2 + 2):
            hd[c, c] += lam * (h[c, c] + 1e-9)
        step = solve(hd, -g)
        if _hold_active(prob.beta, st.pv, step, prob.amax, hd):
            step = solve(hd, -g)
        npv = st.pv + step[:k2]
        project(prob.beta, npv, prob.amax)
        if blurred:
            ncost, na, nb_, nss = blurred_cost(prob, npv)
        else:
            ncost, na, nb_, nss = cost_at(prob, npv)
        if ncost < st.cost:
            rel = (st.cost - ncost) / max(st.cost, 1e-300)
            conv = rel < prob.tol or nss < 1e-12 * n
            return State(npv, ncost, na, nb_, nss), max(lam / 5.0, 1e-7), True, conv
        lam *= 8.0
    return st, lam, False, False


@nb.njit(cache=True)
def lm_blurred(grid, blur, data, d, ft, alpha, cfg):
    """:func:`lm_cartesian` with the optics blur in the model: the fringe is evaluated on
    the eval pixels of ``grid`` (every pixel inside disk ``d``), blurred (``blur`` a
    :class:`Blur`) and compared with ``data`` at its fitted pixels; intensity fitted per
    ``cfg.fit_intensity``, at most ``cfg.max_iter`` iterations. Returns a :class:`Fit`."""
    ma, mb = geometry(grid.exs, grid.eys, d.radius, d.beta)
    prob = Problem(ma, mb, balance_rows(d.beta, d.wb), data, d.beta, blur, cfg.dark,
                   cfg.fit_intensity, cfg.alpha_max, cfg.tol, d.scale, d.offset)
    pv = to_cartesian(d.beta, ft, alpha)
    project(d.beta, pv, prob.amax)
    n = data.size
    k2 = pv.size
    cost, a, b, ss = blurred_cost(prob, pv)
    st = State(pv, cost, a, b, ss)
    lam = 1e-3
    it = 0
    conv = False
    while it < cfg.max_iter:
        it += 1
        fr, jf = _blurred_model(ma, mb, st.pv, prob.dark, blur)
        jt = np.empty((k2 + 2, n))
        res = st.offset + st.scale * fr - data
        for p in range(n):
            for c in range(k2):
                jt[c, p] = st.scale * jf[p, c]
            jt[k2, p] = fr[p] if prob.fit_int else 0.0
            jt[k2 + 1, p] = 1.0 if prob.fit_int else 0.0
        h = jt @ jt.T
        g = jt @ res
        _add_balance(h, g, prob.bal, st.pv)
        st, lam, improved, conv = _damped_step(prob, h, g, st, lam)
        if not improved:
            conv = True
            break
        if conv:
            break
    ft_o, al_o = to_polar(d.beta, st.pv)
    return Fit(ft_o, al_o, st.scale, st.offset, st.cost, st.ss, it, conv)
