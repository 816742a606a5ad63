"""The optics blur of a frame measured from the frame itself (``blur_px: auto``).

The fit's model of a disk is the fringe pattern blurred by a Gaussian point-spread
function of standard deviation ``blur_px`` (:func:`granlab.core.imaging.photoelastic.disk_model`).
A user rarely knows that width: it is the lens, the focus, the camera's pixel
integration and any demosaicing together. Left out of the model, a blur of 0.8 px
lowers the contrast of dense fringes so much that 2-3 fringe-order disks of 40-50 px
leave relative residuals of 0.5-1.2, and some of their fits end in a wrong minimum.

The blur is one number per frame, the same for every disk. The frame solver's blur pass
(:func:`granlab.plugins.force_solver.passes.pass_blur`, :func:`frame_blur`) measures it
on a sample of the frame's most loaded disks (the largest contact-spot G^2 guess per
radius: dense fringes are what the blur changes). Each sample disk is fitted once with all
restarts at a typical width (:data:`BLUR_REF_PX`), then refitted from that solution
(Levenberg-Marquardt only) at every width of a coarse grid (:data:`BLUR_GRID_PX`, px of
the fit grid; extended while the widest width is the best, up to :data:`MAX_BLUR_PX`),
each fit with the intensity that fits the disk better at the reference width (the
frame's scale and offset, or the disk's own from its pixels). The cost of a width is the sum over
the sample of the relative residuals squared, each capped at 1 (the residual of the
disk's mean: a fit that ended in a wrong minimum at one width does not decide the
estimate); a disk fitted badly at every width (above :data:`KEEP_RESIDUAL`) is left out,
and with no disk fitted well no blur is modelled.
The estimate is the minimum found by golden-section search between the best grid width's
neighbours (:func:`golden_min`). Where the cost changes by less than :data:`FLAT_COST`
over the grid (the blur does not show), or the minimum is below :data:`MIN_BLUR_PX`, no
blur is modelled (0).

The width is that of the fit grid's effective point-spread function: with
``resample_diameter_px`` it includes the area averaging onto the coarser grid, and it is
reported in px of the recorded image (divided by the grid's scale).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

#: blur (px of the fit grid) of the sample's reference fit, from which the fit at every
#: width of the grid starts
BLUR_REF_PX = 1.0

#: blur widths tried (standard deviation, px of the fit grid)
BLUR_GRID_PX = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5)

#: the grid is extended by its last step while the least cost is at its widest width,
#: up to this width (px of the fit grid)
MAX_BLUR_PX = 5.0

#: a sample disk whose best relative residual over the grid is above this is left out
#: of the cost (its fit is wrong at every width)
KEEP_RESIDUAL = 0.45

#: golden-section steps between the best grid width's neighbours
GOLDEN_STEPS = 5

#: relative change of the sample's cost over the grid below which the blur is not
#: measurable (estimate 0)
FLAT_COST = 0.02

#: the estimate is not modelled below this width (px): a smaller blur changes no fit
MIN_BLUR_PX = 0.15


def blur_sample(g2_guess: list, radius_px: np.ndarray, loaded: np.ndarray,
                n_sample: int) -> np.ndarray:
    """Indices of the at most ``n_sample`` loaded disks with the largest mean G^2 guess
    per radius (reduced force / px, proportional to the centre fringe order).

    ``g2_guess`` list of (k_i,) reduced contact-force guesses; ``radius_px`` (n,);
    ``loaded`` (m,) candidate disk indices. Returns (<= n_sample,) int indices."""
    if loaded.size == 0 or n_sample <= 0:
        return np.zeros(0, np.int64)
    return np.asarray(loaded[by_load(g2_guess, radius_px, loaded)[:n_sample]], np.int64)


def by_load(g2_guess: list, radius_px: np.ndarray, loaded: np.ndarray) -> np.ndarray:
    """Positions in ``loaded`` ((m,) disk indices) ordered by decreasing mean G^2 guess
    per radius (reduced force / px; ties keep their order). Returns (m,) int."""
    load = np.array([float(np.mean(g2_guess[i])) / float(radius_px[i])
                     if np.size(g2_guess[i]) else 0.0 for i in loaded])
    return np.argsort(-load, kind="stable")


def blur_cost(residuals: np.ndarray) -> np.ndarray:
    """Cost of each grid width: the sum over the sample's disks of the relative residual
    squared, each capped at 1 (NaN: 1).

    ``residuals`` (n_grid, n_sample) relative residuals. Returns (n_grid,)."""
    r2 = np.nan_to_num(np.asarray(residuals, float) ** 2, nan=1.0)
    return np.minimum(r2, 1.0).sum(axis=1)


def vertex(grid_px: np.ndarray, cost: np.ndarray) -> float:
    """Width of least cost: the vertex of the parabola through the best grid point and
    its neighbours, kept within them (px).

    ``grid_px`` (g,) increasing widths, ``cost`` (g,) their costs."""
    g = np.asarray(grid_px, float)
    c = np.asarray(cost, float)
    j = int(np.argmin(c))
    if j == 0 or j == g.size - 1:
        return float(g[j])
    x0, x1, x2 = g[j - 1:j + 2]
    y0, y1, y2 = c[j - 1:j + 2]
    den = (x0 - x1) * (x0 - x2) * (x1 - x2)
    a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den
    b = (x2**2 * (y0 - y1) + x1**2 * (y2 - y0) + x0**2 * (y1 - y2)) / den
    if a <= 0:
        return float(x1)
    return float(np.clip(-b / (2.0 * a), x0, x2))


def measure_blur(residuals, n_sample: int,
                 grid_px: tuple = BLUR_GRID_PX) -> tuple[float, dict]:
    """The frame's blur (px of the fit grid) from the sample's fits:
    ``residuals(sigma_px)`` returns the (n_sample,) relative residuals of the sample
    fitted with blur ``sigma_px``. The cost (:func:`blur_cost`) is evaluated on
    ``grid_px``, then minimised by :data:`GOLDEN_STEPS` golden-section steps between the
    best grid width's neighbours, and the estimate is the vertex of the parabola through
    the final bracket (:func:`vertex`). Returns the estimate (0 below
    :data:`MIN_BLUR_PX`, with a flat cost or an empty sample) and a record of the widths
    tried and their costs."""
    if n_sample <= 0:
        return 0.0, {"blur_px_fit_grid": 0.0, "sample": 0}
    tried: dict[float, np.ndarray] = {}
    grid = np.asarray(grid_px, float)
    for v in grid:
        tried[round(float(v), 4)] = np.asarray(residuals(float(v)), float)
    # disks fitted well at some width measure the blur; one fitted badly everywhere
    # (a wrong minimum) does not
    best = np.nanmin(np.array(list(tried.values())), axis=0)
    keep = best <= KEEP_RESIDUAL
    if not keep.any():
        return 0.0, {"blur_px_fit_grid": 0.0, "sample": int(n_sample), "used": 0}

    def cost(sigma: float) -> float:
        sigma = round(float(sigma), 4)
        if sigma not in tried:
            tried[sigma] = np.asarray(residuals(sigma), float)
        return float(blur_cost(tried[sigma][keep][None, :])[0])

    c = np.array([cost(v) for v in grid])
    while int(np.argmin(c)) == grid.size - 1 and grid[-1] < MAX_BLUR_PX:  # wider blur
        grid = np.r_[grid, grid[-1] + grid[-1] - grid[-2]]
        c = np.r_[c, cost(grid[-1])]
    j = int(np.argmin(c))
    flat = not np.isfinite(c).all() or c.max() - c.min() <= FLAT_COST * c.max()
    if flat:
        est = 0.0
    elif 0 < j < grid.size - 1:
        est = golden_min(cost, grid[j - 1], grid[j + 1])
    else:
        est = float(grid[j])
    est = est if est >= MIN_BLUR_PX else 0.0
    xs = sorted(tried)
    return est, {"blur_px_fit_grid": round(est, 4), "sample": int(n_sample),
                 "used": int(keep.sum()), "grid_px": xs,
                 "cost": [round(cost(x), 5) for x in xs]}


def golden_min(cost, lo: float, hi: float, steps: int = GOLDEN_STEPS) -> float:
    """Minimum of a unimodal ``cost(sigma)`` on [lo, hi]: ``steps`` golden-section steps,
    then the vertex of the parabola through the final three points (px)."""
    g = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = float(lo), float(hi)
    x1, x2 = b - g * (b - a), a + g * (b - a)
    f1, f2 = cost(x1), cost(x2)
    for _ in range(steps):
        if f1 <= f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - g * (b - a)
            f1 = cost(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + g * (b - a)
            f2 = cost(x2)
    xs = np.array([a, x1, x2, b]) if x1 < x2 else np.array([a, x2, x1, b])
    fs = np.array([cost(v) for v in xs])
    j = int(np.clip(np.argmin(fs), 1, 2))
    return vertex(xs[j - 1:j + 2], fs[j - 1:j + 2]) if np.ptp(fs) > 0 else float(xs[j])


def frame_blur(st, s, loaded: np.ndarray, solve_subset):
    """The blur pass of the frame solver: the frame's blur (px of the fit grid) measured
    on the at most ``s.blur_sample`` most loaded of the disks ``loaded`` (module
    docstring), stored in ``st.blur_px`` and ``st.log["blur"]``.

    ``st``, ``s``: the frame's :class:`~.passes.FrameState` and
    :class:`~.passes.FrameSettings`; ``solve_subset(st, idx, s, fit_intensity, start)``
    fits the disks ``idx``. Returns ``s`` with the measured blur in its solver settings."""
    sample = blur_sample(st.g2_guess, st.radius_px, loaded, s.blur_sample)
    own = st.own.copy()
    at_ref = replace(s, solver=replace(s.solver, blur_px=BLUR_REF_PX))
    # each sample disk with the intensity that fits it better: the frame's (kept within
    # x0.8-1.25) or its own pixels' (right where it shows a full fringe order)
    st.own[sample] = False
    ref = solve_subset(st, sample, at_ref, True, None)
    st.own[sample] = True
    ref_own = solve_subset(st, sample, at_ref, True, None)
    better = ref_own["residual"] < np.nan_to_num(ref["residual"], nan=np.inf)
    st.own[sample] = better
    for key in ("ft", "alpha"):
        ref[key][better] = ref_own[key][better]
    start = ([ref["ft"][r, :st.betas[i].size] for r, i in enumerate(sample)],
             [ref["alpha"][r, :st.betas[i].size] for r, i in enumerate(sample)])
    polish = replace(s.solver, n_restarts=0, multistart=0, blur_multistart=0)

    def residuals(sigma_px: float) -> np.ndarray:  # LM from the reference solution
        trial = replace(s, solver=replace(polish, blur_px=sigma_px))
        return solve_subset(st, sample, trial, True, start)["residual"]

    st.blur_px, st.log["blur"] = measure_blur(residuals, sample.size)
    st.own = own
    return replace(s, solver=replace(s.solver, blur_px=st.blur_px))
