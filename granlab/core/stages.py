"""Stage interfaces: the classes every plugin derives from.

Seven stage families (camera, detector, tracker, force_solver, coarse_grainer,
rheology_model, slip_predictor) plus readers, report sections and fluctuation
observables. Per-frame stages follow MDAnalysis' shape — :meth:`PerFrameStage.prepare`, then
:meth:`PerFrameStage.process_frame` once per frame with the frame passed
explicitly (no hidden state between frames), then :meth:`PerFrameStage.merge` of
the partial tables and :meth:`PerFrameStage.conclude` — and declare whether frames
may run in parallel.

Each class nests an ``Options`` model (:class:`~granlab.core.options.StageOptions`)
that validates its YAML block; ``name`` and ``version`` identify results in the run
cache, so bump ``version`` when a change alters results.

Optional capabilities are methods with a default that does nothing, overridden by the
plugins that have them: ``figures`` of force solvers, coarse-grainers and rheology
models (matplotlib ``Figure`` objects by name, written as PNG by the pipeline; a
figure method that raises is a warning in the manifest, not a failed run),
``jit_kernels``/``precompile``/``precompile_ahead`` of per-frame stages (numba warm-up
before the workers start, or earlier in a background process), and of rheology models
``fixed_parameters``, ``diagnostics``, ``wall_fluidity`` and ``slip_anchor`` (how the
measured slip is imposed).
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import pandas as pd

from granlab.core.errors import PluginError
from granlab.core.experiment import Experiment
from granlab.core.imaging.framedata import CalibrationInputs, FrameData, FrameSource
from granlab.core.options import StageOptions, validate_options
from granlab.core.rheology.profiles import ExperimentProfiles, Parameter, SlipAnchor

FAMILIES = (
    "camera",
    "detector",
    "tracker",
    "force_solver",
    "coarse_grainer",
    "rheology_model",
    "slip_predictor",
    "reader",
    "report_section",
    "fluctuation_observable",
)


@dataclass
class StageContext:
    """What a stage may know about the run besides its inputs."""

    experiment: Experiment
    run_dir: Path | None = None
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("granlab"))
    extra: dict[str, Any] = field(default_factory=dict)


class Stage(abc.ABC):  # noqa: B024 - the families below declare the abstract methods
    """Base of every stage class (an ABC: a subclass that leaves an interface method
    abstract is refused when it is registered, naming the method)."""

    family: ClassVar[str] = ""
    name: ClassVar[str] = ""
    version: ClassVar[str] = "0"
    description: ClassVar[str] = ""
    display_options: ClassVar[frozenset[str]] = frozenset()
    """Options that change only what is drawn (e.g. which frame a figure shows): left
    out of :meth:`cache_token`, so that changing them reuses the results."""

    class Options(StageOptions):
        pass

    def __init__(self, options: StageOptions | Mapping[str, Any] | None = None) -> None:
        if isinstance(options, StageOptions):
            if not isinstance(options, self.Options):
                raise TypeError(f"{type(self).__name__} needs {self.Options.__name__}")
            self.options = options
        else:
            where = f"stages.{self.family}.options"
            self.options = validate_options(self.Options, dict(options or {}), where, self.name)

    def cache_token(self) -> dict[str, Any]:
        """What identifies this stage's results: name, version, options."""
        return {
            "plugin": self.name,
            "version": self.version,
            "options": self.options.model_dump(mode="json", exclude=set(self.display_options)),
        }


class PerFrameStage(Stage):
    """A stage that works frame by frame (prepare → process_frame → merge → conclude)."""

    parallel: ClassVar[bool] = True
    needs_image: ClassVar[bool] = True
    lens_aware: ClassVar[bool] = False
    """True: with ``camera.apply: points`` the stage takes the raw frame and
    ``FrameData.lens`` (draws cell geometry in pixels through it; the core maps the
    tables' pixel columns and the coordinates it returns, docs/camera.md). False: it
    gets undistorted frames in either mode."""
    input_tables: ClassVar[tuple[str, ...]] = ()
    output_table: ClassVar[str] = ""
    wants_previous: ClassVar[str] = ""
    """Non-empty (e.g. ``"contacts"``): the stage wants its own output for the previous
    frame, as ``FrameData.tables[wants_previous + "_previous"]`` (a warm start). Within a
    chunk the frames are then processed in order and each one gets the rows the stage
    returned for the previous processed frame of the chunk (the previous *solved* frame
    when the step runs on every N-th frame; matching rows to tracked particles is the
    stage's job); the first frame of a chunk gets none, so results depend on the chunk
    boundaries, which the pipeline then takes from ``run.chunk_size`` and the frame count
    alone (the fewest chunks of at most ``chunk_size`` frames, equal to within one frame; never
    from the worker count) and puts in the step's cache key. A subclass may make it a property
    (e.g. switched by an option); the machinery reads it on the instance."""

    def prepare(self, ctx: StageContext) -> None:
        """Called once, in the parent process, before any frame."""

    def jit_kernels(self) -> Sequence[Any]:
        """The numba kernels this stage runs (:mod:`granlab.core.engine.jit` compiles the ones
        without cached code once, in the parent, before the workers start); default none."""
        return ()

    def precompile(self, frame: FrameData, ctx: StageContext) -> None:  # noqa: B027
        """Run the kernels once on ``frame`` so that they compile; default nothing."""

    def precompile_ahead(self, experiment: Any) -> None:  # noqa: B027
        """Compile the kernels without a frame (for ``experiment``'s settings), e.g. in a
        background process while earlier steps run
        (:func:`granlab.core.engine.jit.compile_ahead`); default nothing: a stage that
        does not override it is compiled by :meth:`precompile` when its step starts."""

    @abc.abstractmethod
    def process_frame(self, frame: FrameData, ctx: StageContext) -> pd.DataFrame:
        """Rows of the output table for one frame (must carry a ``frame`` column)."""

    def merge(self, parts: Sequence[pd.DataFrame]) -> pd.DataFrame:
        """Combine per-frame or per-chunk tables; default: concatenate in frame order."""
        parts = [p for p in parts if p is not None and len(p.columns)]
        if not parts:
            return pd.DataFrame()
        out = pd.concat(parts, ignore_index=True)
        return out.sort_values("frame", kind="stable").reset_index(drop=True)

    def conclude(self, table: pd.DataFrame, ctx: StageContext) -> pd.DataFrame:
        """Post-process the merged table (e.g. a time average); default: unchanged."""
        return table


class Detector(PerFrameStage):
    """Image → ``particles`` rows of one frame (particle = -1)."""

    family = "detector"
    output_table = "particles"


class CameraCalibration(Stage):
    """Runs before detection: the lens model of the experiment's camera
    (:class:`granlab.core.imaging.camera.LensModel`), or None to leave the frames as they are."""

    family = "camera"

    @abc.abstractmethod
    def calibrate(self, inputs: CalibrationInputs, ctx: StageContext) -> Any:
        """A ``LensModel`` (applied to every frame as an undistortion map) or None."""


class Tracker(Stage):
    """``particles`` of all frames → ``trajectories`` (particle ids ≥ 0)."""

    family = "tracker"

    @abc.abstractmethod
    def track(self, particles: pd.DataFrame, ctx: StageContext) -> pd.DataFrame:
        """Link the particles of all frames: the ``trajectories`` table."""


class ForceSolver(PerFrameStage):
    """Image + this frame's disks → ``contacts`` rows (one per disk side).

    The disks arrive as ``FrameData.tables["trajectories"]``: the tracked disks where
    the experiment has them, otherwise (a single frame, untracked particles from a
    detector or a centres file) the ``particles`` numbered 0..n-1 within the frame.
    A solver that warm-starts (``wants_previous``) always gets tracked disks.
    """

    family = "force_solver"
    output_table = "contacts"
    input_tables = ("trajectories",)

    def figures(self, table: pd.DataFrame, ctx: StageContext) -> dict[str, Any]:
        """Figures by name from this step's output ``table``, called after the step ran
        or was reused; written to ``RUN_DIR/experiments/<name>/figures/<step>-<name>.png``.
        Default: none."""
        return {}


class CoarseGrainer(PerFrameStage):
    """Contacts (and trajectories) of a frame → per-frame radial stress rows;
    ``conclude`` turns them into the time-averaged ``stress_profile``.

    ``geometries`` lists the cell kinds it handles; for a ``box`` or ``none`` cell the
    stress step asks for the Cartesian ``stress_map`` table instead (and stores
    ``attrs["cell_stress"]`` of the concluded table, a dict, as the ``stress_cell``
    section of ``results.json``). The trajectories are the disks the forces were
    solved on (see :class:`ForceSolver`)."""

    geometries: ClassVar[tuple[str, ...]] = ("annulus",)

    family = "coarse_grainer"
    output_table = "stress_profile"
    needs_image = False
    input_tables = ("contacts", "trajectories")

    def figures(self, table: pd.DataFrame, ctx: StageContext) -> dict[str, Any]:
        """Figures by name from this step's output ``table``, called after the step ran
        or was reused; written to ``RUN_DIR/experiments/<name>/figures/<step>-<name>.png``.
        Default: none."""
        return {}


class RheologyModel(Stage):
    """A constitutive model: declares parameters, predicts profiles for one experiment.

    ``targets`` names the measured columns the shared fitter compares with
    :meth:`predict`'s output: ``"v_theta"`` (speed profile, fitted in log v) and/or
    ``"mu"`` (μ as a function of the measured I, θ).
    """

    family = "rheology_model"
    parameters: ClassVar[tuple[Parameter, ...]] = ()
    targets: ClassVar[tuple[str, ...]] = ("v_theta",)

    @abc.abstractmethod
    def predict(self, params: Mapping[str, float], data: ExperimentProfiles) -> pd.DataFrame:
        """Predicted profiles on ``data.measured``'s radii: columns ``dr``, ``r`` and any
        of ``v_theta``, ``gamma_dot``, ``g``, ``mu``, ``I``."""

    def slip_anchor(self, data: ExperimentProfiles) -> SlipAnchor:
        """How :meth:`predict` imposes ``data.v_slip_m_s`` on the predicted speed. Default:
        the kinematics' definition (mean speed of the 3 outermost bins equals v_slip);
        a model that anchors otherwise says so here, and the fit records it."""
        return SlipAnchor.outer_bins(data, 3)

    def fixed_parameters(self) -> dict[str, float]:
        """Parameters held at a value by this model's options (not fitted); default none."""
        return {}

    def diagnostics(self, params: Mapping[str, float],
                    data: Sequence[ExperimentProfiles]) -> dict[str, Any]:
        """Extra JSON-able results of a fit at ``params`` (added to ``fit.json``);
        default none."""
        return {}

    def wall_fluidity(self, data: ExperimentProfiles) -> tuple[float, float] | None:
        """Fluidity g (1/s) at the inner and outer wall, for models with a fluidity
        boundary condition (used by the blind slip prediction); default None."""
        return None

    def figures(self, result: Any, data: Sequence[ExperimentProfiles]) -> dict[str, Any]:
        """Figures by name after a fit (its ``FitResult`` and the profiles); written to
        ``RUN_DIR/models/figures/<model>-<name>.png``. Default: none."""
        return {}


class SlipPredictor(Stage):
    """Predicts the outer-wall slip of an experiment from wall-side observables.

    The table passed to :meth:`fit` and :meth:`predict` has one row per experiment
    with at least ``experiment``, ``mae`` (excess fluctuation), ``v_slip`` (m/s, for
    fit) and any other features a predictor may use.
    """

    family = "slip_predictor"

    @abc.abstractmethod
    def fit(self, table: pd.DataFrame) -> dict[str, Any]:
        """Fit the predictor on the walls of ``table``; a JSON-able dict."""

    @abc.abstractmethod
    def predict(self, fitted: Mapping[str, Any], table: pd.DataFrame) -> pd.DataFrame:
        """Columns ``experiment``, ``v_slip_pred``, ``v_slip_lo``, ``v_slip_hi`` (m/s)."""


class FluctuationObservable(Stage):
    """One number per wall from its fluctuation data (:mod:`granlab.core.slip.observables`)."""

    family = "fluctuation_observable"
    input_tables = ("fluctuation_profile",)

    @abc.abstractmethod
    def compute(self, tables: Mapping[str, pd.DataFrame], experiment: Experiment,
                windows: Any) -> dict[str, Any]:
        """``{"value": float, "sem": float or None, ...}`` for one wall."""


class Reader(Stage):
    """Image sources (``kind = "images"``) and foreign tables (``kind = "table"``)."""

    family = "reader"
    kind: ClassVar[str] = "images"
    produces: ClassVar[str] = ""  # for table readers: the granlab table produced
    suffixes: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def can_read(cls, path: Path) -> bool:
        return path.suffix.lower() in cls.suffixes

    def open(self, path: Path) -> FrameSource:
        """The frames of ``path`` (image readers override this)."""
        raise self._wrong_kind("images", path)

    def read_table(self, path: Path, experiment: Experiment) -> pd.DataFrame:
        """The granlab table ``produces`` read from ``path`` (table readers override this)."""
        raise self._wrong_kind("table", path)

    def _wrong_kind(self, wanted: str, path: Path) -> PluginError:
        return PluginError(f"reader {self.name!r} (kind {self.kind!r}) cannot read this file "
                           f"as {wanted}", plugin=self.name, path=str(path),
                           hint=f"name a reader of kind {wanted!r} for it")


class ReportSection(Stage):
    """One section of the report: data first (JSON), then figures and Markdown."""

    family = "report_section"
    order: ClassVar[int] = 100
    title: ClassVar[str] = ""

    @abc.abstractmethod
    def build(self, results: Any) -> dict[str, Any] | None:
        """JSON-able data of the section from a run's results; None if not applicable."""

    def figures(self, data: Mapping[str, Any]) -> dict[str, Any]:
        """Matplotlib figures by name, drawn from ``data`` alone."""
        return {}

    def markdown(self, data: Mapping[str, Any]) -> str:
        return ""

    def conclude(self, doc: Mapping[str, Any]) -> dict[str, Any] | None:
        """Second pass over the finished report document ``doc`` (e.g. a summary): this
        section's data, whose ``sentences`` become ``doc["conclusions"]``; default None
        (the section has no second pass)."""
        return None


FAMILY_BASES: dict[str, type[Stage]] = {
    "camera": CameraCalibration,
    "detector": Detector,
    "tracker": Tracker,
    "force_solver": ForceSolver,
    "coarse_grainer": CoarseGrainer,
    "rheology_model": RheologyModel,
    "slip_predictor": SlipPredictor,
    "reader": Reader,
    "report_section": ReportSection,
    "fluctuation_observable": FluctuationObservable,
}

RegisterCallback = Callable[..., None]
