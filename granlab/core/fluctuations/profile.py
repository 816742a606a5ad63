"""Force-fluctuation profile F(Δr) from the fringe channel, and its near-wall excess.

F(Δr) is the standard deviation of the fringe intensity over time and over the particle
pixels of a ring of width 0.57 d (the paper; its printed formula misses the square),
``F_norm = F / <I>`` with ``<I>`` the mean fringe intensity of all particle pixels over
all frames. Streamed: each frame gives per-ring sums (count, Σ I, Σ I²), merged by
addition, so the image stack is never held in memory. See docs/stages/fluctuations.md.

Uncertainty: the sums are kept per block of ``sem_block_frames`` consecutive frames
(default one frame); ``conclude`` adds, per ring, the delete-one-group replicates of F
and F_norm (``F_jk<g>``, ``F_norm_jk<g>``, one group per block, or per run of blocks
beyond ``sem_groups`` blocks, in time order) and their standard errors ``F_sem``,
``F_norm_sem`` from the replicates' own autocorrelation (Γ-method with an automatic
window, :mod:`granlab.core.kinematics.autocorr`; per ring ``F_autocorr_frames``, median
``sem_autocorrelation_time_frames``). The replicates leave out a frame's pixels from
the pooled sums, so a slow drift of the brightness (which moves the frame's mean away
from the run's) shows in their series. :func:`fluctuation_fit` refits the line on every
replicate, so ``mae_sem`` (the same estimator on the MAE's own replicate series) carries
the correlations between rings (a common brightness change moves all rings together and
cancels in the MAE), and ``mae_noise`` is the MAE that noise of that size alone gives
around the line.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import pandas as pd

from granlab.core.errors import ConfigError, DataError
from granlab.core.experiment import Experiment
from granlab.core.fluctuations import kernels as KF
from granlab.core.fluctuations.debias import debiased_mae, line_deviations
from granlab.core.imaging.geometry import cell_to_px, ring_edges
from granlab.core.imaging.pointmode import raw_label_map
from granlab.core.kinematics import autocorr as AC
from granlab.core.options import StageOptions, option, validate_options
from granlab.core.schemas import validate_table
from granlab.core.stages import FrameData, PerFrameStage, StageContext

_CH = {"red": 0, "green": 1, "blue": 2, "gray": -1}
#: version of :func:`fluctuation_fit`'s result (part of its cache key)
FIT_VERSION = 3
_SUMS = ("count", "sum", "sumsq", "sum_fstd", "sum_fstd2", "n_frames")


class FluctuationOptions(StageOptions):
    ring_width_d: float = option(0.57, "ring width (the paper: 0.57 d)", unit="d", gt=0)
    particle_mask: Literal["threshold", "disks"] = option(
        "threshold", "particle pixels: particle-channel threshold, or inside the detected "
        "disks of the frame (needs trajectories)")
    particle_threshold: float | None = option(
        None, "particle-channel threshold in [0, 1]; None: Otsu per frame (256 bins over "
        "the annulus pixels)", unit="")
    disk_margin_px: float = option(1.5, "disks mode: shrink each disk by this", unit="px")
    fit_column: Literal["F_norm", "F"] = option("F_norm", "column the linear fit uses")
    fit_start_d: float = option(1.0, "inner fit region starts at this Δr", unit="d", ge=0)
    fit_stop_from_outer_d: float | None = option(
        None, "inner fit region ends this far from the outer wall; None: where the excess "
        "region starts", unit="d", ge=0)
    excess_from_outer_d: float | None = option(
        None, "excess (MAE) region starts this far from the outer wall; None: "
        "min(5 d, 0.4 x gap) (the paper sees wall effects up to ~5 d)", unit="d", gt=0)
    excess_stop_from_outer_d: float = option(
        0.0, "excess region ends this far from the outer wall", unit="d", ge=0)
    sem_block_frames: int = option(
        1, "frames per block of the ring sums kept for the standard errors (consecutive "
        "frame indices)", unit="frames", ge=1)
    sem_groups: int = option(
        200, "most delete-one-group replicates (F_jk<g> columns): one per block of frames, "
        "or per run of consecutive blocks when there are more blocks; fewer than 3: no "
        "standard errors", ge=1)


def _edges(experiment: Experiment, opt: FluctuationOptions) -> np.ndarray:
    geo = experiment.geometry
    if geo.kind != "annulus":
        raise ConfigError("fluctuation profiles need an annulus geometry",
                          field="geometry.kind", path=str(experiment.yaml_path))
    return ring_edges(geo.inner_radius_m, geo.outer_radius_m,
                      opt.ring_width_d * experiment.mean_diameter_m)


class FluctuationStage(PerFrameStage):
    """Per-frame ring sums of the fringe channel → ``fluctuation_profile``."""

    name = "fluctuations"
    version = "2"
    description = "F(Δr): std of fringe intensity over time and ring pixels"
    needs_image = True
    lens_aware = True
    parallel = True
    output_table = "fluctuation_profile"
    Options = FluctuationOptions

    def __init__(self, options: Any = None) -> None:
        if options is not None and not isinstance(options, StageOptions):
            options = validate_options(FluctuationOptions, dict(options),
                                       "stages.fluctuations.options", self.name)
        super().__init__(options)
        if self.options.particle_mask == "disks":
            self.input_tables = ("trajectories",)
        self._maps: dict[Any, tuple[np.ndarray, int, int]] = {}

    def _ring_map(self, shape, experiment: Experiment, lens: Any = None):
        edges = _edges(experiment, self.options)
        key = (shape, experiment.centre_px(), experiment.optics.pixel_size_m, len(edges),
               float(edges[0]), float(edges[-1]), lens.model_dump_json() if lens else None)
        if key not in self._maps:
            rings = KF.ring_map(shape, experiment.centre_px(), experiment.optics.pixel_size_m,
                                edges)
            # a raw frame (camera.apply: points): the rings as the lens images them
            self._maps[key] = raw_label_map(*rings, shape, lens) if lens else rings
        return self._maps[key], edges

    def process_frame(self, frame: FrameData, ctx: StageContext) -> pd.DataFrame:
        exp = ctx.experiment
        img = frame.image
        if img is None or img.ndim != 3 or img.shape[2] < 3:
            raise DataError("the fluctuation stage needs an (H, W, 3) image",
                            frame=frame.frame, path=frame.source or None)
        (rmap, row0, col0), edges = self._ring_map(img.shape[:2], exp, frame.lens)
        fc, pc = _CH[exp.optics.fringe_channel], _CH[exp.optics.particle_channel]
        n_rings = len(edges) - 1
        if self.options.particle_mask == "disks":
            mask = self._disk_mask(frame, exp, rmap.shape, row0, col0)
            count, s1, s2 = KF.ring_sums(img, (fc, pc), rmap, row0, col0, n_rings, mask=mask)
        elif self.options.particle_threshold is not None:
            count, s1, s2 = KF.ring_sums(img, (fc, pc), rmap, row0, col0, n_rings,
                                         self.options.particle_threshold)
        else:  # Otsu's threshold of this frame, in the same pass
            count, s1, s2, _ = KF.ring_sums_otsu(img, fc, pc, rmap, row0, col0, n_rings)
        with np.errstate(invalid="ignore", divide="ignore"):
            fstd = np.sqrt(np.maximum(s2 - s1 * s1 / count, 0.0) / (count - 1))
        fstd = np.where(count > 1, fstd, 0.0)
        r = 0.5 * (edges[:-1] + edges[1:])
        return pd.DataFrame({
            "frame": frame.frame, "ring": np.arange(len(r)), "r": r,
            "dr": r - exp.geometry.inner_radius_m, "count": count, "sum": s1, "sumsq": s2,
            "sum_fstd": fstd, "sum_fstd2": fstd**2, "n_frames": 1,
            "block": int(frame.frame) // self.options.sem_block_frames})

    def _disk_mask(self, frame: FrameData, exp: Experiment, shape, row0, col0) -> np.ndarray:
        t = frame.tables.get("trajectories")
        if t is None:
            raise DataError("particle_mask: disks needs the frame's trajectories",
                            frame=frame.frame, table="trajectories")
        if {"x_px", "y_px", "radius_px"} <= set(t.columns):
            x, y, rad = t["x_px"], t["y_px"], t["radius_px"]
        else:
            x, y = cell_to_px(t["x"], t["y"], exp.centre_px(), exp.optics.pixel_size_m)
            rad = t["radius"] / exp.optics.pixel_size_m
        return KF.disk_mask(shape, np.asarray(x) - col0, np.asarray(y) - row0,
                            np.asarray(rad), self.options.disk_margin_px)

    def merge(self, parts: Sequence[pd.DataFrame]) -> pd.DataFrame:
        """Sum the ring sums of frames or chunks (associative: merged parts merge again)."""
        parts = [p for p in parts if p is not None and len(p)]
        if not parts:
            return pd.DataFrame()
        cat = pd.concat(parts, ignore_index=True)
        if "block" not in cat.columns:
            cat["block"] = 0
        g = cat.groupby(["block", "ring"], sort=True)
        out = g[list(_SUMS)].sum()
        out.insert(0, "frame", g["frame"].min())
        out["r"], out["dr"] = g["r"].first(), g["dr"].first()
        return out.reset_index()

    def conclude(self, table: pd.DataFrame, ctx: StageContext) -> pd.DataFrame:
        if table is None or not len(table):
            raise DataError("no fluctuation ring sums to conclude", stage="fluctuations")
        blocks = self.merge([table])
        m = blocks.groupby("ring", sort=True).agg(
            {**{k: "sum" for k in _SUMS}, "r": "first", "dr": "first"}).reset_index()
        n = m["count"].to_numpy(float)
        s1, s2 = m["sum"].to_numpy(float), m["sumsq"].to_numpy(float)
        nf = m["n_frames"].to_numpy(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            fbar = m["sum_fstd"].to_numpy(float) / nf
            fsd = np.sqrt(np.maximum(m["sum_fstd2"].to_numpy(float) / nf - fbar**2, 0.0))
        F, mean_all = _f_of_sums(n, s1, s2)
        reps, sem_info = _replicates(blocks, m["ring"].to_numpy(), (n, s1, s2),
                                     self.options)
        out = pd.DataFrame({
            "dr": m["dr"].to_numpy(float), "F": F, "F_norm": F / mean_all,
            "n_pixels": np.rint(n / np.maximum(nf, 1)).astype(np.int64),
            "r": m["r"].to_numpy(float), "mean_intensity": s1 / np.maximum(n, 1),
            "mean_particle_intensity": mean_all, "F_frame_mean": fbar, "F_frame_std": fsd,
            "n_frames": nf.astype(np.int64)})
        extra: dict[str, Any] = dict(sem_info)  # constant columns: kept in the parquet
        for col, r in (("F", reps[0]), ("F_norm", reps[1])):
            sem, tau, _ = AC.replicate_sem(r) if len(r) >= 3 else (np.nan,) * 3
            extra[f"{col}_sem"] = sem
            extra[f"{col}_autocorr_frames"] = np.asarray(tau) * sem_info["sem_group_frames"]
            extra.update({f"{col}_jk{g}": rep for g, rep in enumerate(r)})
        tau_f = np.broadcast_to(extra["F_autocorr_frames"], len(out))
        extra["sem_autocorrelation_time_frames"] = float(np.nanmedian(tau_f)) if \
            np.isfinite(tau_f).any() else float("nan")
        out = pd.concat([out, pd.DataFrame({k: np.broadcast_to(v, len(out)) for k, v in
                                            extra.items()}, index=out.index)], axis=1)
        return validate_table(out, "fluctuation_profile", stage="fluctuations")


def _f_of_sums(n: np.ndarray, s1: np.ndarray, s2: np.ndarray) -> tuple[np.ndarray, float]:
    """F per ring (NaN below 2 pixels) and the mean particle intensity <I>."""
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.maximum(s2 - s1 * s1 / n, 0.0) / (n - 1)
        mean_all = float(s1.sum() / n.sum())
    return np.where(n > 1, np.sqrt(var), np.nan), mean_all


def _replicates(blocks: pd.DataFrame, rings: np.ndarray, sums: tuple, opt: FluctuationOptions
                ) -> tuple[tuple[list, list], dict[str, Any]]:
    """Delete-one-group replicates of F and F_norm per ring, in time order: groups of
    one block of frames, or of consecutive blocks when there are more than
    ``sem_groups`` blocks; fewer than 3 groups give none. The group details."""
    ids = np.unique(blocks["block"].to_numpy())
    length = max(1, int(np.ceil(ids.size / max(opt.sem_groups, 1))))
    g_n = ids.size // length
    info = {"sem_method": "gamma (flat-top window)", "sem_groups_used": int(g_n),
            "sem_group_frames": float(length * opt.sem_block_frames)}
    if g_n < 3:
        info["sem_groups_used"] = 0
        return ([], []), info
    n, s1, s2 = sums
    pos = np.searchsorted(rings, blocks["ring"].to_numpy())
    grp = np.minimum(np.searchsorted(ids, blocks["block"].to_numpy()) // length, g_n - 1)
    cols = [np.zeros((g_n, rings.size)) for _ in range(3)]
    for arr, c in zip(cols, ("count", "sum", "sumsq")):
        np.add.at(arr, (grp, pos), blocks[c].to_numpy(float))
    reps_f, reps_n = [], []
    for k in range(g_n):
        f, mean_all = _f_of_sums(n - cols[0][k], s1 - cols[1][k], s2 - cols[2][k])
        reps_f.append(f)
        reps_n.append(f / mean_all)
    return (reps_f, reps_n), info


def fluctuation_fit(profile: pd.DataFrame, experiment: Experiment,
                    options: FluctuationOptions | None = None) -> dict[str, Any]:
    """Linear fit F′(Δr) over the inner region; MAE = <|F′ − F|> over the near-wall region.

    Returns a JSON-able dict: ``slope`` (per m), ``intercept`` (at Δr = 0), ``slope_per_d``,
    ``mae``, ``excess_mean`` (signed <F − F′>), ``inner_region_d``/``outer_region_d``
    ([start, stop] in Δr/d), ``n_fit``, ``n_excess``, ``rmse_fit``, ``column``,
    ``diameter_m``; with replicate columns also ``mae_sem``, ``mae_noise``, the
    autocorrelation time, window (frames) and equivalent degrees of freedom behind both
    standard errors (``mae_sem_autocorrelation_time_frames``, ``mae_sem_window_frames``,
    ``mae_sem_dof``; a 95 % interval is ± t₀.₉₇₅(dof) sem) and the noise-debiased
    ``mae_debiased``, ``mae_debiased_sem`` with the excess rings' deviations from the
    line and their errors (``mae_deviations``, ``mae_deviation_sem``;
    :mod:`granlab.core.fluctuations.debias`).

    Raises
    ------
    ConfigError
        when the inner region holds fewer than 2 rings or the excess region none.
    """
    opt = options or FluctuationOptions()
    d = experiment.mean_diameter_m
    gap_d = (experiment.geometry.outer_radius_m - experiment.geometry.inner_radius_m) / d
    col = opt.fit_column
    x = profile["dr"].to_numpy(float) / d
    y = profile[col].to_numpy(float)
    ok = np.isfinite(x) & np.isfinite(y)
    excess_d = opt.excess_from_outer_d
    if excess_d is None:
        excess_d = min(5.0, 0.4 * gap_d)
    stop_d = excess_d if opt.fit_stop_from_outer_d is None else opt.fit_stop_from_outer_d
    inner = (opt.fit_start_d, gap_d - stop_d)
    outer = (gap_d - excess_d, gap_d - opt.excess_stop_from_outer_d)
    fit = ok & (x >= inner[0]) & (x <= inner[1])
    exc = ok & (x >= outer[0]) & (x <= outer[1])
    if fit.sum() < 2:
        raise ConfigError(f"the inner fit region {inner} d holds {int(fit.sum())} rings",
                          field="fluctuations.options.fit_start_d")
    if not exc.any():
        raise ConfigError(f"the excess region {outer} d holds no ring",
                          field="fluctuations.options.excess_from_outer_d")
    slope_d, icpt = np.polyfit(x[fit], y[fit], 1)
    pred = icpt + slope_d * x
    reps = [profile[c].to_numpy(float) for c in _jk_columns(profile, col)]
    frames = float(profile["sem_group_frames"].iloc[0]) if "sem_group_frames" in profile else 1.0
    return {**_debiased(x, y, reps, fit, exc), **_mae_uncertainty(x, y, reps, fit, exc, frames),
        "slope": float(slope_d / d), "slope_per_d": float(slope_d), "intercept": float(icpt),
        "mae": float(np.mean(np.abs(pred[exc] - y[exc]))),
        "excess_mean": float(np.mean(y[exc] - pred[exc])),
        "rmse_fit": float(np.sqrt(np.mean((pred[fit] - y[fit]) ** 2))),
        "inner_region_d": [float(inner[0]), float(inner[1])],
        "outer_region_d": [float(outer[0]), float(outer[1])],
        "n_fit": int(fit.sum()), "n_excess": int(exc.sum()), "column": col,
        "diameter_m": float(d),
    }


def _debiased(x: np.ndarray, y: np.ndarray, reps: list[np.ndarray], fit: np.ndarray,
              exc: np.ndarray) -> dict[str, Any]:
    """``mae_debiased``, its ``_sem`` and the excess rings' ``mae_deviations`` and
    ``mae_deviation_sem`` (:func:`~granlab.core.fluctuations.debias.debiased_mae`; None
    without 3 finite replicates)."""
    r = np.asarray(reps, float)
    if len(reps) < 3 or not np.all(np.isfinite(r[:, fit | exc])):
        return {"mae_debiased": None, "mae_debiased_sem": None, "mae_deviations": None,
                "mae_deviation_sem": None}
    value, sem, dev_sem = debiased_mae(x, y, r, fit, exc)
    dev = line_deviations(x, np.asarray(y, float)[None, :], fit, exc)[0]
    return {"mae_debiased": value, "mae_debiased_sem": sem,
            "mae_deviations": [float(v) for v in dev],
            "mae_deviation_sem": [float(v) for v in dev_sem]}


def _jk_columns(profile: pd.DataFrame, col: str) -> list[str]:
    out, g = [], 0
    while f"{col}_jk{g}" in profile.columns:
        out.append(f"{col}_jk{g}")
        g += 1
    return out


def _line_mae(x: np.ndarray, ys: np.ndarray, fit: np.ndarray, exc: np.ndarray) -> np.ndarray:
    """MAE of each row of ``ys`` (m, n) about its own line fitted over ``fit``."""
    return np.abs(line_deviations(x, ys, fit, exc)).mean(axis=1)


def _mae_uncertainty(x: np.ndarray, y: np.ndarray, reps: list[np.ndarray], fit: np.ndarray,
                     exc: np.ndarray, group_frames: float = 1.0) -> dict[str, Any]:
    """``mae_sem``: the standard error of the MAE from its own time-ordered replicate
    series, with the autocorrelation time of the excess rings' series together
    (:func:`~granlab.core.kinematics.autocorr.pooled_replicate_sem`, as
    :func:`~granlab.core.fluctuations.debias.excess_time`; recorded in frames with
    the last lag summed and the equivalent degrees of freedom ``mae_sem_dof``);
    ``mae_noise``: the MAE of the fitted line plus the replicates' noise alone, the
    noise draws being the replicates' deviations scaled to that standard error
    (:func:`~granlab.core.kinematics.autocorr.scaled_deviations`, which keep the
    replicates' covariance between rings). None without 3 finite replicates."""
    none = {"mae_sem": None, "mae_noise": None, "mae_sem_dof": None,
            "mae_sem_autocorrelation_time_frames": None, "mae_sem_window_frames": None}
    if len(reps) < 3:
        return none
    r = np.asarray(reps, float)
    use = fit | exc
    if not np.all(np.isfinite(r[:, use])):
        return none
    maes = _line_mae(x, r, fit, exc)
    mae_sem, tau, dof = AC.pooled_replicate_sem(maes, r[:, exc])
    slope_d, icpt = np.polyfit(x[fit], y[fit], 1)
    line = icpt + slope_d * x
    noise = float(np.mean(_line_mae(x, line[None, :] + AC.scaled_deviations(r, tau.tau),
                                    fit, exc)))
    return {"mae_sem": mae_sem, "mae_noise": noise,
            "mae_sem_dof": dof,
            "mae_sem_autocorrelation_time_frames": tau.tau * group_frames,
            "mae_sem_window_frames": tau.window * group_frames}
