"""The experiment model: a directory with ``experiment.yaml`` and its frames or tables.

Everything is SI (m, s, kg). ``experiment.yaml`` example::

    name: smooth-mini
    geometry: {kind: annulus, inner_radius_m: 0.15, outer_radius_m: 0.28,
               centre_px: [1450.0, 1450.0], inner_wall: inner-SI, outer_wall: smooth}
    particles: {diameters_m: [0.009, 0.011], fractions: [0.5, 0.5],
                density_kg_m3: 1060, thickness_m: 0.00635, count: 1715}
    optics: {pixel_size_m: 0.0002, particle_channel: red, fringe_channel: green,
             leak_red_into_green: 0.05, leak_green_into_red: 0.03,
             fringe_constant_n_per_m: 250.0, field: dark}
    timing: {frame_interval_s: 0.1}
    drive: {inner_wall_speed_m_s: 0.011, sense: ccw}
    frames: {path: frames, reader: auto}
    camera: {lens: camera.json, flat: flat.tiff, dark: dark.tiff}   # optional
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from granlab.core.errors import ConfigError, DataError
from granlab.core.imaging.camera import CameraBlock
from granlab.core.imaging.geometry import px_to_cell, to_polar
from granlab.core.slip.walls import canonical_wall_name


class _Strict(BaseModel):
    # NaN and infinity are refused in every number of experiment.yaml: an infinite
    # frame interval or a NaN diameter would run silently to meaningless results
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


_Diameter = Annotated[float, Field(gt=0, allow_inf_nan=False)]
_Fraction = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class BoxWalls(_Strict):
    left_px: float
    right_px: float
    top_px: float
    bottom_px: float


class Geometry(_Strict):
    kind: Literal["annulus", "box", "none"] = "annulus"
    inner_radius_m: float | None = Field(None, gt=0, description="R_i, m (annulus)")
    outer_radius_m: float | None = Field(None, gt=0, description="R_o, m (annulus)")
    centre_px: tuple[float, float] | Literal["fit"] | None = Field(
        None, description="cell centre (x_px, y_px), or 'fit'"
    )
    inner_wall: str | None = Field(None, description="catalogue name of the inner wall")
    outer_wall: str | None = Field(None, description="catalogue name of the outer wall")
    box_walls: BoxWalls | Literal["fit"] | None = Field(None, description="box: wall positions")

    @model_validator(mode="after")
    def _check(self) -> Geometry:
        for key in ("inner_wall", "outer_wall"):  # the paper's labels: S.I. -> SI
            name = getattr(self, key)
            if name is not None:

                object.__setattr__(self, key, canonical_wall_name(name) or name)
        if self.kind == "annulus":
            if self.inner_radius_m is None or self.outer_radius_m is None:
                raise ValueError("an annulus needs inner_radius_m and outer_radius_m")
            if self.outer_radius_m <= self.inner_radius_m:
                raise ValueError("outer_radius_m must exceed inner_radius_m")
            if self.centre_px is None:
                raise ValueError("an annulus needs centre_px ([x, y] or 'fit')")
        return self


class Particles(_Strict):
    diameters_m: list[_Diameter] = Field(min_length=1, description="disk diameters, m")
    fractions: list[_Fraction] | None = Field(None,
                                              description="number fraction of each size")
    density_kg_m3: float = Field(1060.0, gt=0, description="bulk density (PSM-4: 1060)")
    thickness_m: float = Field(0.00635, gt=0, description="disk thickness, m")
    count: int | None = Field(None, ge=0, description="number of disks in the cell")

    @model_validator(mode="after")
    def _check(self) -> Particles:
        if self.fractions is None:
            self.fractions = [1.0 / len(self.diameters_m)] * len(self.diameters_m)
        if len(self.fractions) != len(self.diameters_m):
            raise ValueError("fractions must have one entry per diameter")
        if sum(self.fractions) <= 0:
            raise ValueError("fractions must not all be zero")
        return self

    @property
    def mean_diameter_m(self) -> float:
        w = np.asarray(self.fractions, float)
        return float(np.sum(w / w.sum() * np.asarray(self.diameters_m)))

    @property
    def areal_density_kg_m2(self) -> float:
        """rho_A = rho h: the 2-D density of the rheology (P / rho_A is a squared speed)."""
        return self.density_kg_m3 * self.thickness_m


Channel = Literal["red", "green", "blue", "gray"]


class Optics(_Strict):
    pixel_size_m: float = Field(gt=0, description="size of one pixel in the cell plane, m/px")
    particle_channel: Channel = "red"
    fringe_channel: Channel = "green"
    leak_red_into_green: float = Field(0.0, ge=0, le=1, description="fraction of red in green")
    leak_green_into_red: float = Field(0.0, ge=0, le=1, description="fraction of green in red")
    fringe_constant_n_per_m: float | None = Field(None, gt=0, description="f_sigma, N/m")
    field: Literal["dark", "bright"] = "dark"
    calibration: str | None = Field(None, description="calibration file (granlab calibrate)")
    blur_px: float | None = Field(None, ge=0, description="Gaussian blur of the optics "
                                  "(standard deviation), px; unset = measured by the "
                                  "photoelastic solver (blur_px auto)")


class Timing(_Strict):
    frame_interval_s: float = Field(gt=0, description="time between frames, s")


class Drive(_Strict):
    inner_wall_speed_m_s: float = Field(0.0, ge=0, description="inner wall surface speed, m/s")
    sense: Literal["ccw", "cw"] = Field("ccw", description="rotation sense in the cell frame")


class Frames(_Strict):
    path: str = Field("frames", description="directory, TIFF stack or video, relative")
    reader: str = Field("auto", description="reader plugin name, or auto")


class TableInput(_Strict):
    path: str
    format: str = Field("auto", description="reader plugin name for the table, or auto")


class Experiment(_Strict):
    """A validated ``experiment.yaml`` plus the directory it lives in."""

    name: str
    geometry: Geometry
    particles: Particles
    optics: Optics
    timing: Timing
    drive: Drive = Drive()
    frames: Frames | None = Frames()
    tables: dict[str, TableInput] = Field(default_factory=dict)
    camera: CameraBlock | None = Field(None, description="lens, flat field, dark frame, "
                                       "channel registration (docs/camera.md)")
    notes: str = ""
    directory: Path | None = Field(None, exclude=True)
    source_file: Path | None = Field(None, exclude=True,
                                     description="the YAML file it was read from")

    # -- derived -------------------------------------------------------------
    @property
    def mean_diameter_m(self) -> float:
        return self.particles.mean_diameter_m

    @property
    def drive_sign(self) -> float:
        """+1 if the inner wall turns counter-clockwise in the cell frame, else -1."""
        return 1.0 if self.drive.sense == "ccw" else -1.0

    def centre_px(self) -> tuple[float, float]:
        c = self.geometry.centre_px
        if c is None or c == "fit":
            raise ConfigError(
                "the cell centre is not known yet (centre_px: fit is resolved by the detector "
                "or the table reader)", field="geometry.centre_px", path=str(self.yaml_path)
            )
        return (float(c[0]), float(c[1]))

    @property
    def yaml_path(self) -> Path | None:
        """The YAML file the experiment was read from (``directory/experiment.yaml``
        unless it was loaded from another file)."""
        if self.source_file is not None:
            return self.source_file
        return self.directory / "experiment.yaml" if self.directory else None

    def resolve(self, relative: str, field: str | None = None) -> Path:
        """A path of the experiment, relative to its directory; must stay inside it.

        The check is on the path as written (no ``..`` out of the directory, no absolute
        path elsewhere); the file itself may be a symbolic link to data stored
        elsewhere, e.g. a lab's read-only originals linked into the experiment.
        ``field`` (e.g. ``frames.path``) is named in the error."""
        base = (self.directory or Path(".")).resolve()
        p = Path(os.path.normpath(base / relative))
        if base != p and base not in p.parents:
            raise ConfigError(
                f"{field + ': ' if field else ''}path {relative!r} leaves the experiment "
                f"directory {base}", path=str(self.yaml_path), field=field,
                hint="keep frames and tables inside the experiment directory (a symbolic "
                     "link there to data stored elsewhere is fine)")
        return p

    def cell_coordinates(
        self, x_px: np.ndarray, y_px: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, r, theta) in the cell frame for pixel positions."""
        if self.geometry.kind == "annulus":
            centre = self.centre_px()
        else:
            centre = (0.0, 0.0) if self.geometry.centre_px in (None, "fit") else self.centre_px()
        x, y = px_to_cell(x_px, y_px, centre, self.optics.pixel_size_m)
        r, th = to_polar(x, y)
        return x, y, r, th

    def with_centre(self, centre_px: tuple[float, float]) -> Experiment:
        geo = self.geometry.model_copy(update={"centre_px": (float(centre_px[0]),
                                                             float(centre_px[1]))})
        return self.model_copy(update={"geometry": geo})


def load_experiment(path: str | Path) -> Experiment:
    """Read ``experiment.yaml`` from a directory (or the YAML file itself).

    Raises
    ------
    ConfigError
        naming the file and the YAML path of the offending field.
    """
    p = Path(path)
    yml = p / "experiment.yaml" if p.is_dir() else p
    if not yml.exists():
        raise ConfigError(f"no experiment.yaml at {p}", path=str(yml))
    try:
        data = yaml.safe_load(yml.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"cannot parse YAML: {exc}", path=str(yml)) from None
    if not isinstance(data, dict):
        raise ConfigError("experiment.yaml must hold a mapping", path=str(yml))
    try:
        exp = Experiment.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"])
        raise ConfigError(f"{loc}: {err['msg']}", path=str(yml), field=loc) from None
    return exp.model_copy(update={"directory": yml.parent.resolve(),
                                  "source_file": yml.resolve()})


def save_experiment(exp: Experiment, directory: str | Path) -> Path:
    """Write ``experiment.yaml`` (stable key order) into ``directory``."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    data = exp.model_dump(mode="json", exclude={"directory", "source_file"}, exclude_none=True)
    out = d / "experiment.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def require(condition: bool, message: str, **fields) -> None:
    """Raise a DataError unless ``condition``."""
    if not condition:
        raise DataError(message, **fields)
