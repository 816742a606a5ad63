"""Writing a twin experiment directory (same files as a camera + metadata sheet).

``experiment.yaml`` (validated, via :func:`granlab.core.experiment.save_experiment`),
``frames/frame_00000.png`` (RGB 8-bit), ``truth/particles.parquet`` (frame, particle,
x, y, radius, vx, vy, omega; SI), ``truth/contacts.parquet`` (``contacts`` schema,
one row per disk side, both sides equal and opposite), ``truth/truth.json``. Same
inputs and seed give the same bytes.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

import granlab
from granlab.core.experiment import (
    Drive,
    Experiment,
    Frames,
    Geometry,
    Optics,
    Particles,
    Timing,
    save_experiment,
)
from granlab.core.imaging.geometry import cell_to_px
from granlab.core.schemas import validate_table

from .camera import write_camera_files
from .cell import Cell
from .kinematic import Motion
from .render import RenderOptions, group_contacts, illumination_field, render_frame


def image_geometry(cell: Cell, px_per_d: float) -> tuple[float, tuple[int, int], tuple]:
    """Pixel size (m/px), image shape (H, W) and centre (x_px, y_px) for a cell."""
    pix = cell.mean_diameter_m / px_per_d
    side = int(np.ceil(2 * (cell.outer_radius_m + 0.6 * cell.mean_diameter_m) / pix))
    side += side % 2
    # an off-grid centre: a detector must not profit from integer pixel positions
    centre = (0.5 * (side - 1) + 0.3, 0.5 * (side - 1) - 0.2)
    return pix, (side, side), centre


def contact_rows(frame: int, pairs: pd.DataFrame, x: np.ndarray, y: np.ndarray) -> pd.DataFrame:
    """Both disk sides of every unique contact (``contacts`` schema, exact opposites).

    ``pairs``: columns i, j (j < 0 walls), fx, fy (force on i, N), x_c, y_c (m).
    """
    i = pairs["i"].to_numpy(np.int64)
    j = pairs["j"].to_numpy(np.int64)
    fx, fy = pairs["fx"].to_numpy(float), pairs["fy"].to_numpy(float)
    xc, yc = pairs["x_c"].to_numpy(float), pairs["y_c"].to_numpy(float)
    nx, ny = xc - x[i], yc - y[i]
    nrm = np.hypot(nx, ny)
    nx, ny = nx / nrm, ny / nrm
    beta_i = np.arctan2(ny, nx)
    beta_j = np.arctan2(-ny, -nx)
    # alpha: angle from the inward normal (-n) to the force, CCW positive
    alpha = np.arctan2(-nx * fy + ny * fx, -nx * fx - ny * fy)
    f = np.hypot(fx, fy)
    side_j = j >= 0
    rows_i = dict(i=i, j=j, beta=beta_i)
    rows_j = dict(i=j[side_j], j=i[side_j], beta=beta_j[side_j])
    out = []
    for rows, sel in ((rows_i, slice(None)), (rows_j, side_j)):
        out.append(pd.DataFrame({
            "frame": np.full(len(rows["i"]), frame, np.int64), "i": rows["i"], "j": rows["j"],
            "beta": rows["beta"], "alpha": alpha[sel], "f": f[sel],
            "f_n": f[sel] * np.cos(alpha[sel]), "f_t": f[sel] * np.sin(alpha[sel]),
            "x_c": xc[sel], "y_c": yc[sel], "residual": np.zeros(len(rows["i"])),
            "converged": np.ones(len(rows["i"]), bool),
        }))
    df = pd.concat(out, ignore_index=True)
    return df.sort_values(["i", "j"], kind="stable").reset_index(drop=True)


def write_parquet(df: pd.DataFrame, path: Path, meta: dict) -> None:
    """Parquet with granlab metadata (version, producing stage/plugin/options)."""
    table = pa.Table.from_pandas(df, preserve_index=False)
    md = dict(table.schema.metadata or {})
    md[b"granlab"] = json.dumps({"version": granlab.__version__, **meta},
                                sort_keys=True, default=str).encode()
    pq.write_table(table.replace_schema_metadata(md), path)


def _channels(opts: RenderOptions) -> tuple[str, str]:
    """(particle, fringe) channel of the frames: red/green, or gray for single-channel
    renders (no particle channel: detection then sees the fringe image)."""
    return ("gray", "gray") if opts.channels == "gray" else ("red", "green")


def make_experiment(name: str, cell: Cell, pix: float, centre: tuple, interval_s: float,
                    opts: RenderOptions, sense: str, notes: str,
                    plain_walls: bool = False) -> Experiment:
    """The experiment.yaml model. ``plain_walls``: the motion touched the walls as plain
    circles (kinematic mode), so no catalogue wall is named (a named wall means its real
    outline: the force solver puts wall contacts on it, the detector extends its search
    by its features)."""
    inner, outer = (None, None) if plain_walls else (cell.inner.name, cell.outer.name)
    if plain_walls:
        notes = (f"{notes} Kinematic twin: the walls are plain circles standing in for "
                 f"{cell.inner.name} (inner) and {cell.outer.name} (outer).").strip()
    return Experiment(
        name=name,
        geometry=Geometry(kind="annulus", inner_radius_m=cell.inner_radius_m,
                          outer_radius_m=cell.outer_radius_m, centre_px=centre,
                          inner_wall=inner, outer_wall=outer),
        particles=Particles(diameters_m=list(cell.diameters_m), fractions=list(cell.fractions),
                            density_kg_m3=cell.density_kg_m3, thickness_m=cell.thickness_m,
                            count=cell.count),
        optics=Optics(pixel_size_m=pix, particle_channel=_channels(opts)[0],
                      fringe_channel=_channels(opts)[1],
                      leak_red_into_green=opts.leak_red_into_green,
                      leak_green_into_red=opts.leak_green_into_red,
                      fringe_constant_n_per_m=opts.f_sigma_n_per_m, field=opts.field,
                      blur_px=float(opts.blur_sigma_px)),
        timing=Timing(frame_interval_s=interval_s),
        drive=Drive(inner_wall_speed_m_s=cell.inner_wall_speed_m_s, sense=sense),
        frames=Frames(path="frames", reader="auto"),
        notes=notes,
    )


def write_experiment(out_dir: Path, name: str, cell: Cell, motion: Motion, px_per_d: float,
                     opts: RenderOptions, seed: int, truth: dict, sense: str = "ccw",
                     render: bool = True, plain_walls: bool = False) -> Path:
    """Render and write a full experiment directory; returns it. ``plain_walls``: see
    :func:`make_experiment`."""
    out = Path(out_dir)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    (out / "truth").mkdir(parents=True, exist_ok=True)
    pix, shape, centre = image_geometry(cell, px_per_d)
    exp = make_experiment(name, dataclasses.replace(cell, count=int(motion.radius.size)),
                          pix, centre, motion.interval_s, opts, sense, " ".join(cell.notes),
                          plain_walls)
    save_experiment(exp, out)
    if render and opts.camera:
        write_camera_files(out, illumination_field(shape, opts), opts.camera)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    n_frames, n = motion.x.shape
    parts, crows = [], []
    for k in range(n_frames):
        c = contact_rows(k, motion.contacts[k], motion.x[k], motion.y[k])
        crows.append(c)
        if render:
            xp, yp = cell_to_px(motion.x[k], motion.y[k], centre, pix)
            disk_side = c[["i", "beta", "alpha", "f"]]
            per = group_contacts(n, disk_side["i"].to_numpy(), disk_side["beta"].to_numpy(),
                                 disk_side["alpha"].to_numpy(), disk_side["f"].to_numpy())
            img = render_frame(shape, xp, yp, motion.radius / pix, pix, per, opts, rng)
            cv2.imwrite(str(out / "frames" / f"frame_{k:05d}.png"),
                        img if img.ndim == 2 else img[:, :, ::-1])
        parts.append(pd.DataFrame({
            "frame": np.full(n, k, np.int64), "particle": np.arange(n, dtype=np.int64),
            "x": motion.x[k], "y": motion.y[k], "radius": motion.radius,
            "vx": motion.vx[k], "vy": motion.vy[k], "omega": motion.omega[k]}))
    meta = {"stage": "twin", "plugin": "twin", "options": truth.get("generator", {})}
    write_parquet(pd.concat(parts, ignore_index=True), out / "truth" / "particles.parquet", meta)
    contacts = validate_table(pd.concat(crows, ignore_index=True), "contacts", stage="twin")
    write_parquet(contacts, out / "truth" / "contacts.parquet", meta)
    truth = {**truth, "image": {"shape_px": list(shape), "centre_px": list(centre),
                                "pixel_size_m": pix, "px_per_d": px_per_d}}
    (out / "truth" / "truth.json").write_text(json.dumps(_jsonable(truth), indent=1,
                                                         sort_keys=True))
    return out


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(round(float(obj), 12)) if np.isfinite(obj) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    return obj
