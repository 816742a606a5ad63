"""Photoelastic force solvers: ``photoelastic`` (batched inverse) and ``gsquared``.

Both read the fringe channel (``experiment.optics.fringe_channel``) of the prepared
frame and this frame's disks (``FrameData.tables["trajectories"]``) and write the
``contacts`` table, one row per disk side. See docs/stages/force_solver.md.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from granlab.core.errors import ConfigError, DataError
from granlab.core.hookspecs import hookimpl
from granlab.core.imaging.pointmode import raw_walls
from granlab.core.options import StageOptions, option
from granlab.core.schemas import validate_table
from granlab.core.stages import ForceSolver as _ForceSolver
from granlab.core.stages import FrameData, StageContext

from .calibrate import disk_constants
from .contacts import annulus_walls, box_from_disks, detect_contacts
from .frame import solve_frame
from .gsq import g2_initial_guess
from .intensity import IntensitySettings
from .options import BLUR_DEFAULT, PhotoelasticOptions
from .passes import FrameSettings
from .previous import usable_previous
from .solver import SolverSettings


def _geometry(experiment, disks: pd.DataFrame, wall_outline: bool = True,
              wall_tolerance: float = 0.1) -> dict:
    """Wall geometry of a frame for :func:`~.contacts.detect_contacts`. An annulus carries
    its catalogue walls (``wall_outline``; :func:`~.contacts.annulus_walls`) with a contact
    tolerance of ``wall_tolerance`` x the mean disk radius, and the disks' ``edge`` labels
    (a PeGS2 table's wall rows) where the table has them."""
    g = experiment.geometry
    s = experiment.optics.pixel_size_m
    if g.kind == "annulus":
        geo = {"kind": "annulus", "centre_px": experiment.centre_px(),
               "inner_radius_px": g.inner_radius_m / s, "outer_radius_px": g.outer_radius_m / s}
        geo.update(annulus_walls(experiment, wall_outline))
        if len(disks):
            geo["wall_tolerance_px"] = wall_tolerance * float(disks["radius_px"].mean())
        if "edge" in disks:  # the lab's wall-row labels (PeGS2 readers)
            geo["wall_rows"] = disks["edge"].to_numpy(np.int64)
        return geo
    if g.kind == "box":
        if g.box_walls is None or g.box_walls == "fit":
            return box_from_disks(disks["x_px"].to_numpy(), disks["y_px"].to_numpy(),
                                  disks["radius_px"].to_numpy())
        b = g.box_walls
        return {"kind": "box", "left": b.left_px, "right": b.right_px, "top": b.top_px,
                "bottom": b.bottom_px}
    return {"kind": "none"}


def load_calibration(experiment) -> dict:
    """The calibration file named by ``optics.calibration`` (JSON or YAML), or {}."""
    path = experiment.optics.calibration
    if not path:
        return {}
    import json

    import yaml

    p = experiment.resolve(path) if experiment.directory else path
    try:
        text = open(p).read()
        cal = json.loads(text) if str(p).endswith(".json") else yaml.safe_load(text)
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read calibration file: {exc}", path=str(p),
                          field="optics.calibration") from None
    if cal is None:
        return {}
    if not isinstance(cal, dict):
        raise ConfigError("calibration file is not a mapping", path=str(p),
                          field="optics.calibration")
    return cal


def fringe_constant(experiment, override: float | None) -> float:
    """The one f_sigma (N/m): the option, else ``optics.fringe_constant_n_per_m``, else the
    calibration file's global value (else the median of its per-size values)."""
    if override:
        return float(override)
    if experiment.optics.fringe_constant_n_per_m:
        return float(experiment.optics.fringe_constant_n_per_m)
    cal = load_calibration(experiment)
    if cal.get("f_sigma_n_per_m"):
        return float(cal["f_sigma_n_per_m"])
    sizes = [e.get("f_sigma_n_per_m") for e in (cal.get("size_classes") or {}).values()
             if isinstance(e, dict)]
    per = np.array([v for v in sizes if isinstance(v, int | float) and v > 0], float)
    if per.size and np.isfinite(per).any():
        return float(np.nanmedian(per))
    raise ConfigError("no fringe constant: set optics.fringe_constant_n_per_m or "
                      "optics.calibration (granlab calibrate)",
                      field="optics.fringe_constant_n_per_m", path=str(experiment.yaml_path))


def disk_calibration(experiment, disks: pd.DataFrame,
                     override: float | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-disk f_sigma (N/m) and calibrated ``g2_per_load`` (None: none calibrated).

    f_sigma: the option ``fringe_constant_n_per_m``, else ``optics.fringe_constant_n_per_m``
    (one value for every disk), else the calibration file's constant of each disk's size
    class (``size_class`` of the trajectories, an index into
    ``particles.diameters_m``; :func:`~granlab.plugins.force_solver.calibrate.size_entries`),
    falling back to the file's global value. ``g2_per_load`` likewise from the file
    (NaN entries: the kernel's own G^2 curve for that disk).
    """
    n = len(disks)
    cal = load_calibration(experiment)
    sc = disks["size_class"].to_numpy() if "size_class" in disks else np.full(n, -1)
    diameters = experiment.particles.diameters_m
    fixed = override or experiment.optics.fringe_constant_n_per_m
    if fixed:
        fs = np.full(n, float(fixed))
    else:
        fs = disk_constants(cal, diameters, sc, "f_sigma_n_per_m")
        if not np.isfinite(fs).all():
            fs = np.where(np.isfinite(fs), fs, fringe_constant(experiment, None))
    g2 = disk_constants(cal, diameters, sc, "g2_per_load") if cal else None
    if g2 is not None and not np.isfinite(g2).any():
        g2 = None
    return fs, g2


def _frame_inputs(frame: FrameData, ctx: StageContext, plugin: str):
    disks = frame.tables.get("trajectories")
    if disks is None:
        raise DataError("the force solver needs this frame's trajectories", frame=frame.frame,
                        plugin=plugin, table="trajectories")
    if frame.image is None:
        raise DataError("the force solver needs the frame image", frame=frame.frame,
                        plugin=plugin)
    fringe = frame.channel(ctx.experiment.optics.fringe_channel).astype(float)
    return disks.reset_index(drop=True), fringe


def contacts_table(frame: int, disks: pd.DataFrame, res: dict, experiment) -> pd.DataFrame:
    """Rows of the ``contacts`` schema from a :func:`solve_frame`-like result."""
    ids = disks["particle"].to_numpy()
    d = res["disk"]
    other = res["other"]
    j = np.where(other >= 0, ids[np.maximum(other, 0)], other)
    rad = disks["radius"].to_numpy()[d]
    xc = disks["x"].to_numpy()[d] + rad * np.cos(res["beta"])
    yc = disks["y"].to_numpy()[d] + rad * np.sin(res["beta"])
    f, a = res["f"], res["alpha"]
    out = pd.DataFrame({
        "frame": np.full(d.size, frame, int), "i": ids[d], "j": j, "beta": res["beta"],
        "alpha": a, "f": f, "f_n": f * np.cos(a), "f_t": f * np.sin(a), "x_c": xc, "y_c": yc,
        "residual": res["residual"], "converged": res["converged"],
        "f_side": res.get("f_side", f), "alpha_side": res.get("alpha_side", a),
    })
    for key in ("f_n_sem", "f_t_sem"):
        out[key] = res.get(key, np.full(d.size, np.nan))
    out["method"] = res.get("method", np.full(d.size, "fringe", dtype=object))
    return validate_table(out, "contacts", stage="forces")


class PhotoelasticSolver(_ForceSolver):
    """Batched Levenberg–Marquardt inverse of the fringe image of every disk."""

    name = "photoelastic"
    version = "20"  # 2: warm start, per-size calibration; 3: neighbour pass; 4: unloaded disks
    # 5: wall contacts from the real wall outline; 6: 40 restarts, noise-aware restart
    # trigger, blurred scale scan x0.5-x8; 7: blurred-ranked multi-start design (blur_px > 0)
    # 8: large disks fitted on a coarser grid (resample_diameter_px); 9: warm start on by
    # default; 10: the frame's intensity model, uncertainties, converged = determined, G2
    # weak loads; 11: angles the fringes do not determine set to 0 (angle_level);
    # 12: blur_px auto (the optics blur measured per frame); 13: force_level (contact
    # forces the fringes do not tell from zero: method undetermined); 14: angle test on
    # by default; 15: off again (its refits made the demo's force step several times slower)
    # 16: the angle and force tests' refits hold an active angle bound; angle test screened
    # 17: the frame's intensity scale measured before the main fit; own-intensity refit
    # started from good fixed-intensity fits; 18: bright disks fit their own intensity in
    # the main fit; 19: warm start only within warm_max_travel_d of inner-wall travel
    # 20: LM steps hold contacts on their cone's boundary (active constraints)
    description = ("batched LM fit of contact forces to the fringe image, analytic "
                   "Jacobian, balance in the solve, third-law reconciliation")
    # remapped frames in either camera.apply mode: on raw frames the per-disk forces
    # scatter 3x more (docs/camera.md); raw_walls below serves lens-aware subclasses
    lens_aware = False

    display_options = frozenset({"figure_frame"})  # the figure, not the forces

    Options = PhotoelasticOptions

    @property
    def wants_previous(self) -> str:
        """``"contacts"`` with ``warm_start`` on: the pipeline then passes the previous
        solved frame of the chunk as ``FrameData.tables["contacts_previous"]`` (a table
        a caller passes there is used whatever the option)."""
        return "contacts" if self.options.warm_start else ""

    def prepare(self, ctx: StageContext) -> None:
        fringe_constant(ctx.experiment, self.options.fringe_constant_n_per_m)

    def jit_kernels(self) -> list:
        """The numba kernels the solve calls from Python (:mod:`granlab.core.engine.jit`)."""
        from granlab.core.imaging.photoelastic import grid_model

        from .solver import jit_kernels

        return [*jit_kernels(SolverSettings()), grid_model]

    def precompile(self, frame: FrameData, ctx: StageContext) -> None:
        """Solve seven touching disks of ``frame`` (:func:`_cluster`) and two synthetic
        disks (:meth:`precompile_ahead`): compiles (or loads) every kernel of the solve,
        once in the parent before the workers start (:mod:`granlab.core.engine.jit`)."""
        disks = frame.tables.get("trajectories")
        if disks is None or frame.image is None or disks.empty:
            return
        small = FrameData(frame.frame, frame.image, {"trajectories": _cluster(disks, 7)},
                          frame.source)
        self.process_frame(small, StageContext(ctx.experiment, None, ctx.log, ctx.extra))
        self.precompile_ahead(ctx.experiment)  # the solver's kernels, whatever was fitted

    def precompile_ahead(self, experiment) -> None:
        """Compile the solver's kernels without a frame: :func:`.solver.warm_up` with the
        stage's settings for ``experiment`` (a blur of 1 px where it is measured per
        frame, so that the blurred passes compile too); run by
        :func:`granlab.core.engine.jit.compile_ahead` in a background process. The few
        per-frame kernels outside the solve compile in the workers on their first
        frame."""
        from .solver import warm_up

        settings = self.settings(experiment)
        if self.blur_px(experiment) == "auto":
            settings = replace(settings, blur_px=1.0)
        warm_up(settings)

    def settings(self, experiment) -> SolverSettings:
        o = self.options
        return SolverSettings(dark=experiment.optics.field == "dark",
                              fit_intensity=o.fit_intensity, balance_weight=o.balance_weight,
                              max_iter=o.max_iter, alpha_max=o.alpha_max,
                              restart_residual=o.restart_residual, n_restarts=o.restarts,
                              restart_noise_factor=o.restart_noise_factor,
                              restart_model_factor=o.restart_model_factor,
                              multistart=o.multistart, multistart_keep=o.multistart_keep,
                              g2_match=o.g2_match, blur_px=_fixed_blur(self.blur_px(experiment)),
                              blur_multistart=o.blur_multistart,
                              blur_multistart_keep=o.blur_multistart_keep,
                              blur_multistart_max_fraction=o.blur_multistart_max_fraction,
                              blur_multistart_min_residual=o.blur_multistart_min_residual)

    def frame_settings(self, experiment, g2_per_load=None) -> FrameSettings:
        """The :class:`~.passes.FrameSettings` of these options."""
        o = self.options
        inten = IntensitySettings(scale=o.intensity_scale, offset=o.intensity_offset,
                                  saturation=o.saturation, own_fringes=o.own_fringes,
                                  unloaded_floor=o.unloaded_floor,
                                  unloaded_noise_factor=o.unloaded_noise_factor)
        return FrameSettings(self.settings(experiment), inten, o.contact_tolerance,
                             o.spot_fraction, o.g2_threshold, o.rim_fraction, o.max_residual,
                             g2_per_load, o.reconcile_balance, o.neighbour_pass,
                             o.neighbour_rounds, o.neighbour_restarts, o.uncertainty_rel,
                             o.weak_fringes, o.mu_p,
                             resample_diameter_px=o.resample_diameter_px,
                             angle_level=o.angle_level, force_level=o.force_level,
                             blur_auto=self.blur_px(experiment) == "auto")

    def blur_px(self, experiment) -> float | str:
        """The optics blur (px) modelled in the fit: the option (``"auto"``: measured per
        frame, :mod:`.blur_estimate`), else ``optics.blur_px``, else :data:`BLUR_DEFAULT`."""
        if self.options.blur_px == "auto":
            return "auto"
        if self.options.blur_px is not None:
            return float(self.options.blur_px)
        given = getattr(experiment.optics, "blur_px", None)
        return BLUR_DEFAULT if given is None else float(given)

    def process_frame(self, frame: FrameData, ctx: StageContext) -> pd.DataFrame:
        disks, fringe = _frame_inputs(frame, ctx, self.name)
        if disks.empty:
            return validate_table(pd.DataFrame(columns=["frame", "i", "j", "beta", "alpha", "f",
                                  "f_n", "f_t", "x_c", "y_c", "residual", "converged"]),
                                  "contacts", stage="forces")
        exp = ctx.experiment
        o = self.options
        f_sigma, g2_per_load = disk_calibration(exp, disks, o.fringe_constant_n_per_m)
        unit = f_sigma * exp.optics.pixel_size_m
        geo = raw_walls(_geometry(exp, disks, o.wall_outline, o.wall_tolerance), frame.lens)
        res = solve_frame(fringe, disks["x_px"].to_numpy(), disks["y_px"].to_numpy(),
                          disks["radius_px"].to_numpy(), geo, unit,
                          self.frame_settings(exp, g2_per_load),
                          previous=usable_previous(frame.tables.get("contacts_previous"),
                                                   frame.frame, exp, o.warm_max_travel_d),
                          ids=disks["particle"].to_numpy())
        table = contacts_table(frame.frame, disks, res, exp)
        table.attrs["blur_px"] = {str(frame.frame): res["blur_px"]}  # per frame, px
        if ctx.run_dir is not None and frame.frame == o.figure_frame:
            from .figure import draw_force_network

            name = ctx.extra.get("experiment_name", exp.name)
            out = Path(ctx.run_dir) / "experiments" / name / "figures"
            draw_force_network(fringe, disks, table, out / f"forces_frame_{frame.frame:05d}.png",
                               exp.optics.pixel_size_m, f"{exp.name} frame {frame.frame}")
        return table


    def merge(self, parts) -> pd.DataFrame:
        """The frames' contacts in frame order, with ``attrs["blur_px"]`` (frame -> the
        optics blur modelled in its fit, px) of every part."""
        out = super().merge(parts)
        blur = {}
        for p in parts:
            blur.update((getattr(p, "attrs", None) or {}).get("blur_px") or {})
        out.attrs["blur_px"] = dict(sorted(blur.items(), key=lambda kv: int(kv[0])))
        return out


def _fixed_blur(blur) -> float:
    return 0.0 if blur == "auto" else float(blur)


class GSquaredSolver(_ForceSolver):
    """Fast force estimate from G^2 alone (Σ|F| from the disk's mean G^2, split among
    contacts by spot G^2); directions along the normals (alpha = 0)."""

    name = "gsquared"
    version = "3"  # 2: per-size calibration; 3: wall contacts from the real wall outline
    description = "G2-only force estimate per disk and per contact (screening)"
    # remapped frames in either camera.apply mode: on raw frames the per-disk forces
    # scatter 3x more (docs/camera.md); raw_walls below serves lens-aware subclasses
    lens_aware = False

    class Options(StageOptions):
        contact_tolerance: float = option(0.4, "pair gap tolerance, fraction of mean radius", "")
        spot_fraction: float = option(0.25, "G2 spot radius, fraction of R", "")
        g2_threshold: float = option(0.0, "minimum spot G2 to keep a contact", "1/px^2")
        rim_fraction: float = option(0.1, "rim band left out, fraction of R", "")
        fringe_constant_n_per_m: float | None = option(None, "override f_sigma", "N/m")
        wall_outline: bool = option(True, "contacts with an annulus wall from its real "
                                    "outline (as photoelastic)", "")
        wall_tolerance: float = option(0.1, "gap tolerance of a wall-outline contact, "
                                       "fraction of the mean disk radius", "")

    def process_frame(self, frame: FrameData, ctx: StageContext) -> pd.DataFrame:
        from .frame import crop_disk
        from .reconcile import reconcile

        disks, fringe = _frame_inputs(frame, ctx, self.name)
        exp = ctx.experiment
        o = self.options
        f_sigma, g2_per_load = disk_calibration(exp, disks, o.fringe_constant_n_per_m)
        unit = f_sigma * exp.optics.pixel_size_m
        x, y, r = (disks[c].to_numpy() for c in ("x_px", "y_px", "radius_px"))
        geo = raw_walls(_geometry(exp, disks, o.wall_outline, o.wall_tolerance), frame.lens)
        cl = detect_contacts(x, y, r, fringe, geo, o.contact_tolerance,
                             o.spot_fraction, o.g2_threshold)
        crops, fracs = zip(*(crop_disk(fringe, x[i], y[i], r[i]) for i in range(len(x)))) \
            if len(x) else ((), ())
        guesses, _, _ = g2_initial_guess([np.nan_to_num(c) for c in crops], r,
                                         np.asarray(fracs).reshape(-1, 2),
                                         [cl.beta[cl.of(i)] for i in range(len(x))],
                                         exp.optics.field, o.rim_fraction,
                                         g2_per_load)
        f_side = np.zeros(cl.disk.size)
        for i in range(len(x)):
            f_side[cl.of(i)] = guesses[i] * unit[i]
        a_r, f_r = reconcile(cl.disk, cl.other, cl.beta, np.zeros_like(f_side), f_side,
                             np.ones_like(f_side), 0.0)
        res = {"disk": cl.disk, "other": cl.other, "beta": cl.beta, "alpha": np.zeros_like(f_r),
               "f": f_r, "f_side": f_side, "alpha_side": np.zeros_like(f_r),
               "residual": np.full(f_r.size, np.nan), "converged": np.ones(f_r.size, bool),
               "method": np.full(f_r.size, "g2_total", dtype=object)}
        return contacts_table(frame.frame, disks, res, exp)


@hookimpl
def register_force_solvers(register):
    register(PhotoelasticSolver)
    register(GSquaredSolver)


@hookimpl
def register_commands(cli):
    from .calibrate import calibrate_command

    cli.add_command(calibrate_command)


def _cluster(disks, n: int):
    """The ``n`` disks of the table ``disks`` (``x_px``, ``y_px``) nearest to the one
    closest to their median position: neighbours in contact, so that a warm-up solve
    fits contact forces (the first rows of a table are scattered over the cell)."""
    x, y = disks["x_px"].to_numpy(float), disks["y_px"].to_numpy(float)
    i0 = int(np.argmin(np.hypot(x - np.median(x), y - np.median(y))))
    near = np.argsort(np.hypot(x - x[i0], y - y[i0]), kind="stable")[:n]
    return disks.iloc[np.sort(near)].reset_index(drop=True)
