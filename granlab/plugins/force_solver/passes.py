"""The passes of the frame solver (:func:`granlab.plugins.force_solver.frame.solve_frame`).

One frame is solved by an ordered list of passes (:data:`PASSES`) over one
:class:`FrameState` (the frame's per-disk arrays) with one :class:`FrameSettings`:

1. :func:`pass_unloaded` -- the frame's black level, scale and pixel noise
   (:mod:`.intensity`); disks without fringe signal carry no force.
   :func:`pass_blur` -- with ``blur_auto``, the optics blur measured on the frame
   (:mod:`.blur_estimate`) and modelled in every later fit.
   :func:`pass_scale` -- the frame's intensity scale measured on a sample of its most
   loaded disks (:mod:`.frame_scale`).
2. :func:`pass_fringe` -- every loaded disk fitted: the bright ones with their own
   intensity (kept where their fit shows at least a fringe order), the others with the
   frame's intensity fixed.
3. :func:`pass_own_intensity` -- disks fitted with the frame's intensity whose fit shows
   at least a fringe order refit with their own (from that fit where it is good); the
   frame's scale refined from every disk with its own.
4. :func:`pass_neighbours` -- failed disks re-solved from their neighbours' sides.
5. :func:`~.angles.pass_angles` -- force angles the fringes do not determine set to 0
   (a likelihood-ratio test, :mod:`.tangential`).
6. :func:`pass_uncertainty` -- per-contact standard errors (:mod:`.uncertainty`).
   :func:`~.significance.pass_significance` -- contact forces the fringes do not tell
   from zero set to 0 (method ``undetermined``; a likelihood-ratio test).
7. :func:`pass_g2` -- weak disks whose fringe fit failed: forces from the G^2 of their
   contact spots.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from granlab.core.imaging.photoelastic import flamant_geometry

from .angles import pass_angles
from .blur_estimate import frame_blur
from .contacts import ContactList
from .frame_scale import fit_pixels, frame_scale, own_refit
from .gsq import disk_g2_stats, spot_g2_forces
from .intensity import (
    IntensitySettings,
    background_signal,
    disk_signal,
    frame_offset,
    max_fringe_order,
    refined_scale,
    unloaded_disks,
)
from .neighbours import neighbour_pass as _neighbour_pass
from .significance import pass_significance
from .solver import SolverSettings, pack_batch, solve_batch
from .uncertainty import contact_sem


@dataclass(frozen=True)
class FrameSettings:
    """Settings of :func:`solve_frame` (the ``photoelastic`` stage's options).

    ``solver``: the per-disk fit; ``intensity``: the frame's intensity model
    (:mod:`.intensity`); ``tol_frac``, ``spot_frac``, ``g2_threshold``: contact detection
    (:func:`~.contacts.detect_contacts`); ``rim_frac``: rim band left out of the fit;
    ``max_residual``: relative residual above which a fit has failed; ``g2_per_load``:
    calibrated mean G^2 per load of the first guesses (a float or (n,) array, None: the
    kernel's curve); ``reconcile_balance``: weight of disk balance in the third-law
    reconciliation; ``neighbour_pass`` / ``neighbour_rounds`` / ``neighbour_restarts``:
    the re-solve of failed disks from their neighbours; ``uncertainty_rel``: a disk is
    converged when every contact's ``f_n_sem`` and ``f_t_sem`` are at most this fraction
    of the disk's mean contact force; ``weak_fringes``: a loaded disk whose fringe fit
    failed and whose fit shows fewer fringe orders than this gets its contact forces from
    the contact-spot G^2 (:func:`~.gsq.spot_g2_forces`); ``mu_p``: the
    interparticle friction coefficient against which |f_t| / f_n is reported;
    ``resample_diameter_px``: disks wider than this are fitted on a coarser grid of about
    this many pixels per diameter (:mod:`.resample`; None or 0: as recorded);
    ``angle_level``: significance level of the test that keeps a contact's force angle
    only where the fringes reject alpha = 0 (:mod:`.angles`; 0, the default: every angle
    as fitted); ``force_level``: significance level of the test that keeps a contact's
    force only where the fringes reject f = 0 (:mod:`.significance`; 0: off);
    ``blur_auto``: measure the optics blur on ``blur_sample`` of the frame's most loaded
    disks and model it (:mod:`.blur_estimate`; ``solver.blur_px`` unused).
    """

    solver: SolverSettings = field(default_factory=SolverSettings)
    intensity: IntensitySettings = field(default_factory=IntensitySettings)
    tol_frac: float = 0.4
    spot_frac: float = 0.25
    g2_threshold: float = 0.0
    rim_frac: float = 0.1
    max_residual: float = 0.55
    g2_per_load: object = None
    reconcile_balance: float = 1.0
    neighbour_pass: bool = True
    neighbour_rounds: int = 2
    neighbour_restarts: int | None = 0
    uncertainty_rel: float = 0.15
    weak_fringes: float = 0.3
    mu_p: float = 0.5
    resample_diameter_px: float | None = None
    angle_level: float = 0.0
    force_level: float = 0.0
    blur_auto: bool = False
    blur_sample: int = 6


@dataclass
class FrameState:
    """Per-frame arrays the passes of :func:`solve_frame` read and fill (n disks)."""

    fringe: np.ndarray
    radius_px: np.ndarray
    unit: np.ndarray
    cl: ContactList
    crops: list
    fracs: np.ndarray
    betas: list
    g2_guess: list
    guesses: list
    alphas: list | None = None
    warm: np.ndarray | None = None
    noise: float = 0.0
    background: list | None = None
    bg_signal: float = 0.0
    scale: float = 1.0
    offset: float = 0.0
    signal: np.ndarray | None = None
    unloaded: np.ndarray | None = None
    own: np.ndarray | None = None
    out: dict | None = None
    method: np.ndarray | None = None
    sem_n: np.ndarray | None = None
    sem_t: np.ndarray | None = None
    fit_ok: np.ndarray | None = None
    zeroed: np.ndarray | None = None
    undetermined: np.ndarray | None = None
    blur_px: float | None = None
    grid_scale: float = 1.0
    log: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.crops)

    def intensity(self, idx: np.ndarray) -> np.ndarray:
        """(len(idx), 2) intensity rows for a batch: the frame's, or 0 (the disk's own)
        for the disks that determine their own."""
        rows = np.tile([self.scale, self.offset], (len(idx), 1))
        if self.own is not None:
            rows[self.own[idx]] = 0.0
        return rows


def _solve_subset(st: FrameState, idx: np.ndarray, s: FrameSettings, fit_intensity: bool,
                  start: tuple | None = None) -> dict:
    """Solve the disks ``idx`` in one batch (``start``: (ft list, alpha list) warm starts)
    with the state's intensity rows."""
    ft0 = [st.guesses[i] for i in idx] if start is None else start[0]
    al0 = None if start is None else start[1]
    warm = None if start is None else np.ones(idx.size, bool)
    if start is None and st.warm is not None:
        al0 = [st.alphas[i] for i in idx]
        warm = st.warm[idx]
    batch = pack_batch([st.crops[i] for i in idx], st.radius_px[idx], st.fracs[idx],
                       [st.betas[i] for i in idx], s.rim_frac, ft0, al0, warm,
                       st.intensity(idx))
    return solve_batch(batch, replace(s.solver, fit_intensity=fit_intensity))


def _store(st: FrameState, idx: np.ndarray, new: dict, only_better: bool = False) -> None:
    for row, i in enumerate(idx):
        r_new, r_old = new["residual"][row], st.out["residual"][i]
        if only_better and np.isfinite(r_old) and not (r_new < r_old):
            continue
        k = st.betas[i].size
        for key in ("ft", "alpha"):
            st.out[key][i, :k] = new[key][row, :k]
        for key in ("scale", "offset", "residual"):
            st.out[key][i] = new[key][row]


def _loaded(st: FrameState) -> np.ndarray:
    ncon = np.array([b.size for b in st.betas])
    return np.flatnonzero(~st.unloaded & (ncon > 0))


def _orders(st: FrameState, idx: np.ndarray, s: FrameSettings) -> np.ndarray:
    """Fringe orders the stored fits of the disks ``idx`` show."""
    return _orders_of(st, idx, st.out, s, stored=True)


def _orders_of(st: FrameState, idx: np.ndarray, res: dict, s: FrameSettings,
               stored: bool = False) -> np.ndarray:
    """Fringe orders (len(idx),) the fits ``res`` of the disks ``idx`` show: rows as
    ``idx`` (a batch result), or as the frame's disks with ``stored``."""
    out = np.zeros(idx.size)
    for row, i in enumerate(idx):
        xs, ys, _ = fit_pixels(st, i, s.rim_frac)
        k = st.betas[i].size
        r = i if stored else row
        out[row] = max_fringe_order(xs, ys, st.radius_px[i], st.betas[i],
                                    res["ft"][r, :k], res["alpha"][r, :k])
    return out


#: a disk is bright when its fringe signal is at least this fraction of the frame's
#: bright disks' (98th percentile): it may show a full fringe order, whatever a fit at
#: a wrong frame scale would say
BRIGHT_FRACTION = 0.25


def _bright(st: FrameState, idx: np.ndarray) -> np.ndarray:
    """(len(idx),) bool: the disks ``idx`` whose signal is :data:`BRIGHT_FRACTION` of the
    frame's bright disks' or more."""
    sig = st.signal[idx]
    return sig >= BRIGHT_FRACTION * np.nanpercentile(sig, 98)


def _own_allowed(s: FrameSettings) -> bool:
    """Whether disks may get their own intensity (``fit_intensity``, dark field)."""
    return bool(s.solver.fit_intensity and s.solver.dark)


def pass_unloaded(st: FrameState, s: FrameSettings) -> None:
    """The frame's black level and pixel noise; disks without fringe signal are unloaded
    (zero force, method ``unloaded``)."""
    pix = [fit_pixels(st, i, s.rim_frac)[2] for i in range(st.n)]
    dark = s.solver.dark
    st.offset = s.intensity.offset if s.intensity.offset is not None else \
        frame_offset(pix, dark)
    st.scale = s.intensity.scale if s.intensity.scale is not None else \
        max(s.intensity.saturation - st.offset, 1e-6)
    st.signal = disk_signal(pix, st.offset, dark)
    spread = st.bg_signal = background_signal(st.background)
    if s.intensity.unloaded_noise_factor > 0:
        st.unloaded = unloaded_disks(st.signal, st.noise, spread, s.intensity) if dark else \
            np.zeros(st.n, bool)
    else:
        st.unloaded = np.zeros(st.n, bool)
    st.method[st.unloaded] = "unloaded"
    st.log["unloaded"] = int(st.unloaded.sum())


def pass_blur(st: FrameState, s: FrameSettings) -> FrameSettings | None:
    """With ``s.blur_auto``: the frame's blur measured on its most loaded disks
    (:func:`~.blur_estimate.frame_blur`); the settings that model it (None: off)."""
    return frame_blur(st, s, _loaded(st), _solve_subset) if s.blur_auto else None


def pass_scale(st: FrameState, s: FrameSettings) -> None:
    """The frame's intensity scale measured on a sample of its most loaded disks, fitted
    with their own intensity (:func:`~.frame_scale.frame_scale`), before the main fit."""
    frame_scale(st, s, _loaded(st), _solve_subset)


def pass_fringe(st: FrameState, s: FrameSettings) -> None:
    """Every loaded disk fitted. The bright ones (:func:`_bright`) are fitted with their
    own intensity and keep it where their fit shows at least ``own_fringes`` orders;
    the others, and the bright ones that do not, with the frame's intensity (scale and
    offset) fixed. Fitting a bright disk with its own intensity at once spares the
    refit of :func:`pass_own_intensity`: on demo frames the same forces at a quarter
    less CPU (docs/photoelastic.md)."""
    idx = _loaded(st)
    if idx.size:
        free = idx[_bright(st, idx)] if _own_allowed(s) else idx[:0]
        fixed = np.setdiff1d(idx, free)
        if free.size:
            st.own[free] = True
            new = _solve_subset(st, free, s, fit_intensity=True)
            keep = _orders_of(st, free, new, s) >= s.intensity.own_fringes
            _store(st, free[keep], {key: v[keep] for key, v in new.items()})
            st.own[free[~keep]] = False
            fixed = np.union1d(fixed, free[~keep])
            st.log["fringe_own"] = int(keep.sum())
        if fixed.size:
            _store(st, fixed, _solve_subset(st, fixed, s, fit_intensity=False))
        st.method[idx] = "fringe"
    st.log["fringe"] = int(idx.size)


def pass_own_intensity(st: FrameState, s: FrameSettings) -> None:
    """Disks fitted with the frame's intensity whose fit shows at least ``own_fringes``
    fringe orders are re-solved with their own intensity
    (:func:`~.frame_scale.own_refit`: from their fixed-intensity fit where it is good);
    kept where that fit still shows them and fits better. The frame's scale is then
    refined from every disk with its own intensity and the other loaded disks re-solved
    (warm) if it moved by more than 3 %."""
    idx = _loaded(st)
    if not _own_allowed(s) or idx.size == 0:
        return
    rest = idx[~st.own[idx]]
    cand = rest[_orders(st, rest, s) >= s.intensity.own_fringes] if rest.size else rest
    if cand.size:
        st.own[cand] = True
        new = own_refit(st, cand, s, _solve_subset)
        old = {i: (st.out["ft"][i].copy(), st.out["alpha"][i].copy()) for i in cand}
        r_old = st.out["residual"][cand]
        better = ~np.isfinite(r_old) | (new["residual"] < r_old)
        keep = (_orders_of(st, cand, new, s) >= s.intensity.own_fringes) & better
        _store(st, cand[keep], {key: v[keep] for key, v in new.items()})
        st.own[cand[~keep]] = False
        for i in cand[~keep]:
            st.out["ft"][i], st.out["alpha"][i] = old[i]
    strong = np.flatnonzero(st.own)
    new_scale = refined_scale(st.out["scale"], st.own, st.scale, s.intensity)
    st.log["own_intensity"] = int(strong.size)
    weak = np.setdiff1d(idx, strong)
    if abs(new_scale / st.scale - 1.0) > 0.03 and weak.size:
        ratio = np.sqrt(st.scale / new_scale)  # weak fringes: intensity ~ scale * f^2
        st.scale = new_scale
        start = ([np.maximum(st.out["ft"][i, :st.betas[i].size] * ratio, 1e-3) for i in weak],
                 [st.out["alpha"][i, :st.betas[i].size] for i in weak])
        _store(st, weak, _solve_subset(st, weak, s, False, start))
        st.log["rescaled"] = int(weak.size)


def pass_neighbours(st: FrameState, s: FrameSettings) -> None:
    """Failed disks re-solved from their converged neighbours (third law)."""
    if not s.neighbour_pass or st.n < 2:
        return
    st.out["residual"][st.unloaded] = 0.0  # trusted zero-force neighbours
    st.log["neighbour_pass"] = _neighbour_pass(
        st.out, st.cl, st.crops, st.radius_px, st.fracs, s.rim_frac, st.g2_guess, st.unit,
        s.solver, s.max_residual, s.neighbour_rounds, s.neighbour_restarts,
        st.intensity(np.arange(st.n)))
    st.out["residual"][st.unloaded] = np.nan


def pass_uncertainty(st: FrameState, s: FrameSettings) -> None:
    """Per-contact standard errors from the Jacobian at each fitted disk's solution."""
    floor = max(st.noise, s.intensity.unloaded_floor / np.sqrt(12.0) / 2.0)
    st.fit_ok = np.zeros(st.n, bool)
    for i in _loaded(st):
        k = st.betas[i].size
        xs, ys, d = fit_pixels(st, i, s.rim_frac)
        if xs.size < 8:
            continue
        wb = s.solver.balance_weight * np.sqrt(xs.size) / (2.0 * st.radius_px[i])
        sn, stt = contact_sem(xs, ys, d, st.radius_px[i], st.betas[i], st.out["ft"][i, :k],
                              st.out["alpha"][i, :k],
                              (st.out["scale"][i], st.out["offset"][i], bool(st.own[i])), wb,
                              floor, s.solver.dark)
        st.sem_n[i, :k] = sn
        st.sem_t[i, :k] = stt
        res = st.out["residual"][i]
        fr = st.out["scale"][i] * _fringe(xs, ys, st, i, s)
        rms = float(np.sqrt(np.mean((st.out["offset"][i] + fr - d) ** 2)))
        # a weak disk's fit is good when it leaves only the noise and its fringes stand
        # out of it (a fit of noise alone does not)
        visible = fr.size >= 8 and \
            np.sort(fr)[-8:].mean() >= max(3.0 * floor, 1.5 * st.bg_signal)
        st.fit_ok[i] = (np.isfinite(res) and res <= s.max_residual) or \
            (rms <= 2.0 * floor and visible)


def _fringe(xs, ys, st: FrameState, i: int, s: FrameSettings) -> np.ndarray:
    k = st.betas[i].size
    ma, mb = flamant_geometry(xs, ys, float(st.radius_px[i]), st.betas[i],
                              float(st.radius_px[i]) / 200.0)
    ang = st.betas[i] + np.pi + st.out["alpha"][i, :k]
    ft = st.out["ft"][i, :k]
    pv = np.r_[ft * np.cos(ang), ft * np.sin(ang)]
    ph = np.pi * np.hypot(ma @ pv, mb @ pv)
    return np.sin(ph) ** 2 if s.solver.dark else np.cos(ph) ** 2


def pass_g2(st: FrameState, s: FrameSettings) -> None:
    """Loaded disks below ``weak_fringes`` whose fringe fit failed (residual above
    ``max_residual`` and above the pixel noise), or whose fit is worse than their mean
    intensity (relative residual above 1, whatever fringe orders it shows): normal
    contact forces from their contact-spot G^2 (method ``g2``). A fit that is good but
    not determined keeps its forces (on weak twin disks it is closer than the G^2
    estimate)."""
    idx = _loaded(st)
    weak = idx[~st.fit_ok[idx]]
    if weak.size == 0:
        return
    # a fit worse than the disk's mean intensity (relative residual > 1) predicts fringes
    # the pixels do not show: its fringe orders are no evidence of a strong disk
    worse = st.out["residual"][weak] > 1.0
    weak = weak[(_orders(st, weak, s) < s.weak_fringes) | worse]
    field = "dark" if s.solver.dark else "bright"
    for i in weak:
        _, spots = disk_g2_stats(np.nan_to_num(st.crops[i]), float(st.radius_px[i]),
                                 tuple(st.fracs[i]), st.betas[i], s.rim_frac, s.spot_frac)
        # Gaussian pixel noise adds 1.5 sigma^2 to the 4-direction G^2 stencil
        spots = np.maximum(spots - 1.5 * st.noise**2, 0.0)
        ft = spot_g2_forces(spots, st.scale, st.radius_px[i], field, s.rim_frac,
                            s.spot_frac)
        k = ft.size
        st.out["ft"][i, :k] = ft
        st.out["alpha"][i, :k] = 0.0
        st.sem_n[i, :k] = np.nan
        st.sem_t[i, :k] = np.nan
        st.method[i] = "g2"
    st.log["g2"] = int(weak.size)


PASSES = (pass_unloaded, pass_blur, pass_scale, pass_fringe, pass_own_intensity, pass_neighbours,
          pass_angles, pass_uncertainty, pass_significance, pass_g2)
"""The passes of :func:`solve_frame`, in order."""

FIT_GRID_PASSES = (pass_blur, pass_scale, pass_fringe, pass_own_intensity, pass_neighbours,
                   pass_angles, pass_uncertainty, pass_significance)
"""The passes that fit the fringes: they run on the coarser grid of large disks
(``FrameSettings.resample_diameter_px``); the others see the recorded pixels."""

_LEGACY = {"tol_frac", "spot_frac", "g2_threshold", "rim_frac", "max_residual",
           "g2_per_load", "reconcile_balance", "neighbour_pass", "neighbour_rounds",
           "neighbour_restarts", "uncertainty_rel", "weak_fringes", "mu_p",
           "resample_diameter_px", "angle_level", "force_level", "blur_auto",
           "blur_sample"}


def frame_settings(settings=None, **options) -> FrameSettings:
    """A :class:`FrameSettings` from a FrameSettings, a bare SolverSettings or None, with
    keyword overrides of its fields (``unloaded_noise_factor`` goes to ``intensity``;
    ``blur_px``: a width in px for the solver, or ``"auto"`` for ``blur_auto``)."""
    if isinstance(settings, FrameSettings):
        fs = settings
    else:
        fs = FrameSettings(solver=settings or SolverSettings())
    if "unloaded_noise_factor" in options:
        fs = replace(fs, intensity=replace(
            fs.intensity, unloaded_noise_factor=float(options.pop("unloaded_noise_factor"))))
    if "blur_px" in options:
        blur = options.pop("blur_px")
        auto = isinstance(blur, str) and blur.strip().lower() == "auto"
        fs = replace(fs, blur_auto=auto, solver=replace(
            fs.solver, blur_px=0.0 if auto or blur is None else float(blur)))
    bad = set(options) - _LEGACY
    if bad:
        raise TypeError(f"solve_frame got unknown options {sorted(bad)}")
    return replace(fs, **options)
