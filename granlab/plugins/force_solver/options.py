"""Options of the ``photoelastic`` force stage (docs/stages/force_solver.md).

The stage's configuration (``stages.forces.options`` of the pipeline config) is validated
against :class:`PhotoelasticOptions`; ``docs/configuration.md`` is generated from it.
"""

from __future__ import annotations

from typing import Literal

from pydantic import field_validator

from granlab.core.options import StageOptions, option

#: default fit resolution of large disks, px per diameter (docs/stages/force_solver.md)
RESAMPLE_DEFAULT_PX = 64.0

#: the optics blur modelled where neither the option nor ``optics.blur_px`` gives one:
#: measured on each frame (:mod:`.blur_estimate`; docs/stages/force_solver.md)
BLUR_DEFAULT = "auto"


class PhotoelasticOptions(StageOptions):
    """Options of :class:`granlab.plugins.force_solver.PhotoelasticSolver`."""

    contact_tolerance: float = option(0.4, "pair gap tolerance, fraction of the pair's "
                                      "mean radius (walls: of the mean radius)", "")
    spot_fraction: float = option(0.25, "G2 spot radius (and depth inside the rim), "
                                  "fraction of R", "")
    g2_threshold: float = option(0.0, "minimum spot G2 on both sides to keep a contact "
                                 "(0 = keep every geometric contact)", "1/px^2")
    rim_fraction: float = option(0.1, "rim band left out of the fit, fraction of R", "")
    balance_weight: float = option(3.0, "weight of the force/torque balance rows", "")
    max_iter: int = option(40, "LM iterations per start", "")
    restarts: int = option(40, "extra starts when the fit is poor", "")
    restart_residual: float = option(0.45, "relative residual above which to restart", "")
    restart_noise_factor: float = option(
        3.0, "also restart (at most 12 times) while the relative residual exceeds this "
        "many times the one the disk's own pixel noise explains (noise from its mixed "
        "4th differences; floor 0.02, capped by restart_residual; 0: off); acceptance "
        "(max_residual) unchanged", "")
    restart_model_factor: float = option(
        0.0, "restart past restart_residual only where the residual exceeds this many "
        "times the batch's model floor (median residual / noise residual of the disks "
        "below restart_residual: noise plus model error) in noise units; 0: off, the "
        "noise-aware threshold alone", "")
    multistart: int | None = option(None, "cheap starts (quasi-random total, "
                                    "per-contact shares and alpha, a few LM steps on a "
                                    "pixel subsample) tried after all restarts failed; "
                                    "None: 128 without blur_px, 0 with it", "")
    multistart_keep: int = option(5, "best cheap starts polished on all pixels", "")
    blur_multistart: int = option(
        128, "with blur_px > 0: cheap starts for the disks still failing after the "
        "batch's restarts (a second pass), their LM steps and polish on the pixels of "
        "sparse fringes (< 0.15 per px), ranked with the blurred model (0: off)", "")
    blur_multistart_keep: int = option(8, "best blurred-ranked cheap starts polished "
                                       "(the 3 best of them by the blurred cost refitted "
                                       "with the blur)", "")
    blur_multistart_max_fraction: float = option(
        0.25, "blurred-ranked starts only in a batch (frame) where at most this "
        "fraction of the disks failed (more points at the model, e.g. forces out of "
        "balance, not at the starts)", "")
    blur_multistart_min_residual: float = option(
        0.3, "blurred-ranked starts only for disks whose relative residual is above "
        "this and the restart threshold", "")
    g2_match: bool = option(False, "first-start total from G2 matched with the disk's "
                            "own contact geometry and blur (not the global G2 law)", "")
    max_residual: float = option(0.55, "relative residual above which a disk is flagged "
                                 "converged = false", "")
    alpha_max: float = option(1.2, "bound on |alpha|", "rad")
    blur_px: float | Literal["auto"] | None = option(
        None, "Gaussian blur of the optics modelled in the fit (standard deviation); "
        "auto: measured on each frame's most loaded disks (docs/stages/force_solver.md); "
        "None: optics.blur_px, else auto", "px")
    fit_intensity: bool = option(True, "a disk whose fit shows at least own_fringes "
                                 "fringe orders gets its own intensity scale and "
                                 "offset (off: every disk the frame's)", "")
    intensity_scale: float | None = option(None, "fringe intensity scale of the frame "
                                           "(a calibration; None: the saturation "
                                           "level minus the black level, refined from "
                                           "the disks with own intensity)", "")
    intensity_offset: float | None = option(None, "black level of the fringe channel "
                                            "(None: from the disks)", "")
    saturation: float = option(1.0, "saturation level of the fringe channel (1 for "
                               "images scaled to [0, 1])", "")
    own_fringes: float = option(1.0, "fringe orders a disk's fit must show for its own "
                                "intensity scale and offset", "")
    uncertainty_rel: float = option(0.15, "a disk is converged when every contact's "
                                    "f_n_sem and f_t_sem are at most this fraction of "
                                    "its mean contact force", "")
    weak_fringes: float = option(0.3, "a loaded disk whose fringe fit failed and that "
                                 "shows fewer fringe orders takes its forces from the "
                                 "contact-spot G2 (method g2)", "")
    angle_level: float = option(0.0, "significance level of the test that keeps a "
                                "contact's force angle only where the fringes reject "
                                "alpha = 0 (likelihood ratio, e.g. 0.01; 0: off, "
                                "every angle as fitted)", "")
    force_level: float = option(0.0, "significance level of the test that keeps a "
                                "contact's force only where the fringes reject f = 0 "
                                "(likelihood ratio, e.g. 0.01; sides that fail: method "
                                "undetermined, no force; 0: off)", "")
    mu_p: float = option(0.5, "interparticle friction coefficient: the fraction of "
                         "contacts with |f_t| > mu_p f_n is reported", "")
    reconcile_balance: float = option(1.0, "weight of disk balance in the third-law "
                                      "reconciliation", "")
    fringe_constant_n_per_m: float | None = option(None, "override f_sigma", "N/m")
    warm_start: bool = option(True, "start each disk from its previous solved frame's "
                              "solution (same tracked neighbours, converged there); the "
                              "pipeline then solves each chunk's frames in order (the "
                              "first cold) and keeps run.chunk_size chunks whatever "
                              "the workers", "")
    warm_max_travel_d: float = option(
        0.4, "warm start only from a previous solved frame at most this far back in "
        "inner-wall travel (frame gap x frame interval x drive speed / mean diameter; "
        "farther apart the previous forces are a worse start than the G2 guess); "
        "0: any distance, and always without a drive", "d")
    neighbour_pass: bool = option(True, "re-solve failed disks from their converged "
                                  "neighbours' sides of the shared contacts (third "
                                  "law), the other contacts completed to balance; a "
                                  "new fit is kept where its residual is lower", "")
    neighbour_rounds: int = option(2, "rounds of the neighbour pass (a disk recovered "
                                   "in one round seeds its neighbours in the next)", "")
    neighbour_restarts: int = option(0, "solver restarts of a disk in the neighbour "
                                     "pass (its LM starts from the third-law guess)", "")
    unloaded_noise_factor: float = option(
        3.0, "a disk whose fringe signal (99th percentile above the black level) is at "
        "most this many times the background pixel noise, or below unloaded_floor, "
        "shows no fringe: zero force, converged (0: off)", "")
    unloaded_floor: float = option(2.0 / 255.0, "fringe signal below which a disk is "
                                   "unloaded even on a noise-free image (about two "
                                   "grey levels of an 8-bit image)", "")
    resample_diameter_px: float | None = option(
        RESAMPLE_DEFAULT_PX, "disks wider than this are fitted on a coarser grid of "
        "about this many pixels per diameter (exact area averaging; forces in N as "
        "usual); None or 0: every disk at its recorded resolution", "px")

    wall_outline: bool = option(True, "contacts with an annulus wall from its real "
                                "outline (catalogue walls named by the experiment: "
                                "innies, outies, leaves; rotation estimated per frame); "
                                "off: plain circles with radial normals", "")
    wall_tolerance: float = option(0.1, "gap tolerance of a wall-outline contact, "
                                   "fraction of the mean disk radius", "")
    figure_frame: int = option(0, "frame whose force-network figure is written to "
                               "RUN_DIR/experiments/<name>/figures (-1: none)", "")

    @field_validator("blur_px")
    @classmethod
    def _blur(cls, v):
        if isinstance(v, int | float) and v < 0:
            raise ValueError("blur_px must be none, auto or >= 0 px")
        return v

    @field_validator("resample_diameter_px")
    @classmethod
    def _resample_target(cls, v):
        if v is not None and v != 0 and not v >= 8:
            raise ValueError("resample_diameter_px must be none, 0 (off) or >= 8 px")
        return v
