"""Camera corrections benchmark (issue 21): lens calibration, flat field, cost.

1. **Lens.** Mini-cell kinematic twins rendered with and without 1 % barrel distortion
   at the frame edge (same seed: the same disks, noise and motion). The pipeline runs
   to kinematics on the undistorted render, on the distorted one without calibration,
   and on the distorted one with the ``cell`` calibration. Reported: fitted k1, centre
   errors in the cell frame (RMS over all disks and over the outer 20 % of the frame
   radius), the fitted wall-row radii against the truth, v(Δr) of the three outer
   rings against the undistorted run in units of its standard error, and the
   centres-only alternative (undistorting detected centres instead of frames).
2. **Flat field.** Twins with uniform light and with 30 % vignetting at the frame
   edge; F(Δr) and the MAE of the fluctuation stage (threshold mask) on the vignetted
   frames, without correction, with the twin's flat image and with a flat fitted from
   the disks (``granlab flat-from-disks``), against the uniform render.
3. **Registration.** A twin whose fringe channel is shifted by (2, -1.5) px and
   magnified by 1.003: the offset measured from the disks, and what is left after
   correcting with it.
4. **Cost.** Undistortion of a 2900 x 2900 RGB frame on one thread: the 8-bit
   ``cv2.remap`` fast path, the float32 path with a flat field, the map itself (once
   per lens), and undistorting 1715 centres.
5. **Points mode** (``camera.apply: points``: raw frames, mapped coordinates) against
   frames mode on the same renders: centres and v(Δr) with the ``cell`` calibration,
   F(Δr) and the MAE of a distorted and vignetted twin with the flat field, forces and
   force angles of lab-like frames imaged through the edge region of the lens, and
   the cost of the mapping per frame.

Run:  python benchmarks/bench_camera.py [--quick] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from _camera_points import (  # noqa: E402
    best_thread_ms,
    force_part,
    pipeline_forces_part,
    points_cost,
)
from _results import table, target, write_result  # noqa: E402

from granlab.core.experiment import load_experiment  # noqa: E402
from granlab.core.imaging.camera import (  # noqa: E402
    CameraBlock,
    radial_lens,
    undistort_image,
    undistort_points,
    undistortion_maps,
)

K1 = -0.01
VIGNETTING = 0.3


def twin(work: Path, name: str, frames: int, camera: dict | None, light: bool = True,
         seed: int = 3) -> Path:
    from granlab.plugins.twin import synth

    out = work / name
    if not (out / "truth" / "truth.json").is_file():
        render = {"camera": camera} if camera else {}
        if not light:
            render.update(illumination=0.0, illumination_tilt=0.0)
        synth(out, cell="mini", frames=frames, seed=seed, mode="kinematic", render=render)
    return out


def with_camera(src: Path, name: str, block: dict) -> Path:
    """A copy of the twin ``src`` whose experiment.yaml has the camera ``block``."""
    import yaml

    out = src.parent / name
    if not out.is_dir():
        shutil.copytree(src, out)
    doc = yaml.safe_load((out / "experiment.yaml").read_text())
    doc["camera"] = block
    (out / "experiment.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def run(work: Path, exp_dir: Path, tag: str, camera: str, until: str = "kinematics") -> Path:
    from granlab.core.engine.pipeline import analyze

    cfg = {"experiments": [{"name": "e", "path": str(exp_dir)}],
           "stages": {"camera": {"plugin": camera}}, "models": [],
           "run": {"figures": False}}
    out = work / f"run-{tag}"
    analyze(cfg, out, until=until)
    return out / "experiments" / "e"


def centre_errors(parts: pd.DataFrame, exp, outer_rho: float = 0.8) -> tuple[float, float, int]:
    """RMS centre error (px) in the cell frame: all disks, disks beyond ``outer_rho``
    of the frame half-width; matched count."""
    t = pd.read_parquet(exp.directory / "truth" / "particles.parquet")
    pix = exp.optics.pixel_size_m
    half = 0.5 * max(cv2.imread(str(next((exp.directory / "frames").iterdir()))).shape[:2])
    errs, rho = [], []
    for f, p in parts.groupby("frame"):
        tf = t[t["frame"] == f]
        dist, j = cKDTree(np.c_[tf["x"], tf["y"]] / pix).query(np.c_[p["x"], p["y"]] / pix)
        ok = dist < 5
        errs.append(dist[ok])
        rho.append(np.hypot(tf["x"].to_numpy()[j[ok]], tf["y"].to_numpy()[j[ok]]) / pix / half)
    e, r = np.concatenate(errs), np.concatenate(rho)
    return (float(np.sqrt(np.mean(e**2))), float(np.sqrt(np.mean(e[r > outer_rho] ** 2))),
            len(e))


def lens_part(work: Path, frames: int) -> tuple[list, list, list]:
    clean = twin(work, "clean", frames, None)
    bent = twin(work, "bent", frames, {"edge_distortion": K1})
    exp = load_experiment(clean)
    dirs = {"undistorted render": run(work, clean, "clean", "none"),
            "1 % distortion, no calibration": run(work, bent, "raw", "none"),
            "1 % distortion, cell calibration": run(
                work, with_camera(bent, "bent-frames", {"apply": "frames"}), "cell", "cell"),
            "1 % distortion, cell calibration, points mode": run(
                work, with_camera(bent, "bent-points", {"apply": "points"}), "points",
                "cell")}
    res = json.loads((dirs["1 % distortion, cell calibration"] / "results.json").read_text())
    fit = res["camera"]["fit"]
    vel0 = pd.read_parquet(dirs["undistorted render"] / "velocity_profile.parquet")
    rows, z_cell = [], []
    for label, d in dirs.items():
        parts = pd.read_parquet(d / "particles.parquet")
        rms, rms_out, n = centre_errors(parts, exp)
        vel = pd.read_parquet(d / "velocity_profile.parquet")
        both = np.isfinite(vel["v_theta"].to_numpy()) & np.isfinite(vel0["v_sem"].to_numpy())
        idx = np.flatnonzero(both)[-3:]  # the three outer rings holding disks
        z = (np.abs(vel["v_theta"].to_numpy()[idx] - vel0["v_theta"].to_numpy()[idx])
             / vel0["v_sem"].to_numpy()[idx])
        if label.endswith("cell calibration"):
            z_cell = z
        rows.append([label, rms, rms_out, n, float(z.max())])
    # wall-row radii: the truth is the mean radius of the innermost / outermost lane
    t = pd.read_parquet(bent / "truth" / "particles.parquet")
    pix = exp.optics.pixel_size_m
    lane = 0.35 * exp.mean_diameter_m / pix
    walls = []
    pres = json.loads((dirs["1 % distortion, cell calibration, points mode"]
                       / "results.json").read_text())
    for run_fit in (fit, pres["camera"]["fit"]):  # the points run calibrates again
        for k, f in enumerate(run_fit["raw_frames"]):
            r = np.hypot(*t.loc[t["frame"] == f, ["x", "y"]].to_numpy().T) / pix
            r_in, r_out = r[r < r.min() + lane].mean(), r[r > r.max() - lane].mean()
            walls.append((run_fit["inner_row_px"][k] / r_in - 1,
                          run_fit["outer_row_px"][k] / r_out - 1))
    walls = np.abs(np.array(walls))
    tabs = [
        table("Lens: centres and v(Δr) (mini twin, kinematic)",
              ["render / correction", "centre RMS, px", "RMS beyond 0.8 of half-width, px",
               "disks", "max |Δv|/SE, 3 outer rings"], rows,
              notes=f"{frames} frames, 1262 x 1262 px, 50 px/d; centre errors in the cell "
              "frame against the truth; Δv against the undistorted render's run. Fitted "
              f"k1 = {fit['k1']:.5f} (true {K1}); wall-row radii off by at most "
              f"{100 * walls.max():.3f} %. Points mode: no frame remapped, detections "
              "undistorted (camera.apply: points)."),
    ]
    pts = rows[3]
    tgs = [
        target("centre RMS, cell calibration, 1 % lens", "<= 0.2 px",
               f"{rows[2][1]:.3f} px", rows[2][1] <= 0.2),
        target("wall-row radii (both modes)", "<= 0.05 %", f"{100 * walls.max():.3f} %",
               walls.max() <= 5e-4),
        target("v of 3 outer rings", "<= 1 SE",
               f"max {max(z_cell):.2f} SE", max(z_cell) <= 1.0),
        target("points mode: centre RMS all / beyond 0.8", "<= 0.2 px",
               f"{pts[1]:.3f} / {pts[2]:.3f} px", max(pts[1], pts[2]) <= 0.2),
        target("points mode: v of 3 outer rings", "<= 1 SE", f"max {pts[4]:.2f} SE",
               pts[4] <= 1.0),
    ]
    return tabs, tgs, rows


def flat_part(work: Path, frames: int) -> tuple[list, list]:
    from granlab.core.engine.registry import Registry
    from granlab.core.fluctuations.profile import (
        FluctuationOptions,
        FluctuationStage,
        fluctuation_fit,
    )
    from granlab.core.imaging.flatfit import flat_from_disks, save_flat
    from granlab.core.imaging.frames import open_frames, prepare_image
    from granlab.core.imaging.pointmode import points_lens
    from granlab.core.stages import FrameData, StageContext

    uni = twin(work, "uniform", frames, None, light=False)
    vig = twin(work, "vignetted", frames, {"vignetting": VIGNETTING}, light=False)
    reg, opts = Registry(), FluctuationOptions()

    def profile(exp):
        stage, ctx = FluctuationStage(opts), StageContext(exp)
        stage.prepare(ctx)
        src = open_frames(exp, reg)
        lens = points_lens(exp)  # as frame_data hands it to the stage
        parts = [stage.process_frame(FrameData(i, prepare_image(src.read(i), exp),
                                               lens=lens), ctx) for i in range(len(src))]
        prof = stage.conclude(stage.merge(parts), ctx)
        return prof, fluctuation_fit(prof, exp, opts)

    e_uni, e_vig = load_experiment(uni), load_experiment(vig)
    e_flat = e_vig.model_copy(update={"camera": CameraBlock(flat="calibration/flat.png")})
    flat, _ = flat_from_disks(e_vig, reg, frames=5)
    save_flat(flat, vig / "calibration" / "flat-disks.png")
    e_disks = e_vig.model_copy(update={"camera": CameraBlock(
        flat="calibration/flat-disks.png")})
    ref, ref_fit = profile(e_uni)
    rows, out = [], {}
    for label, exp in (("uniform light", e_uni), ("30 % vignetting, no correction", e_vig),
                       ("30 % vignetting, flat field", e_flat),
                       ("30 % vignetting, flat fitted from the disks", e_disks)):
        prof, fit = profile(exp) if exp is not e_uni else (ref, ref_fit)
        z, dmae = _deviation(prof, fit, ref, ref_fit)
        rows.append([label, float(np.nanmax(z)), float(np.mean(z[np.isfinite(z)] <= 1)),
                     fit["mae"], fit["mae_sem"], float(dmae)])
        out[label] = (z, dmae)
    z, dmae = out["30 % vignetting, flat field"]
    tabs = [table("Flat field: F(Δr) and MAE (mini twin, kinematic)",
                  ["render / correction", "max |ΔF_norm|/SE", "rings within 1 SE", "MAE",
                   "MAE SE", "|ΔMAE|/SE"], rows,
                  notes=f"{frames} frames; fluctuation stage (threshold mask); Δ against the "
                  "uniform-light render of the same disks; SE = jackknife standard error.")]
    tgs = [target("F(Δr), 30 % vignetting, flat field", "<= 1 SE",
                  f"max {np.nanmax(z):.2f} SE", bool(np.nanmax(z) <= 1.0)),
           target("MAE, same", "<= 1 SE",
                  f"{dmae:.2f} SE", bool(dmae <= 1.0))]
    lens_tab, lens_tgs = _flat_through_lens(work, frames, profile, ref)
    return tabs + lens_tab, tgs + lens_tgs


def _deviation(prof, fit, ref, ref_fit):
    z = (np.abs(prof["F_norm"] - ref["F_norm"]) / ref["F_norm_sem"]).to_numpy()
    return z, abs(fit["mae"] - ref_fit["mae"]) / ref_fit["mae_sem"]


def _flat_through_lens(work: Path, frames: int, profile, undistorted) -> tuple[list, list]:
    """Frames vs points mode on twins rendered through the 1 % lens with uniform light
    and with 30 % vignetting (flat field applied): the flat-field check against the
    same-lens uniform render in the same mode, and F_norm against the undistorted one."""
    lit = load_experiment(twin(work, "bent-uniform", frames, {"edge_distortion": K1},
                               light=False))
    vig = load_experiment(twin(work, "bent-vignetted", frames, {
        "vignetting": VIGNETTING, "edge_distortion": K1}, light=False))
    rows, tgs = [], []
    for mode in ("frames", "points"):
        cam = CameraBlock(lens="truth/lens.json", apply=mode)
        ref, ref_fit = profile(lit.model_copy(update={"camera": cam}))
        prof, fit = profile(vig.model_copy(update={"camera": cam.model_copy(
            update={"flat": "calibration/flat.png"})}))
        z, dmae = _deviation(prof, fit, ref, ref_fit)
        ratio = (ref["F_norm"] / undistorted["F_norm"]).to_numpy()
        rows.append([mode, float(np.nanmedian(ratio)), float(np.nanmax(z)), float(dmae)])
        tgs.append(target(f"{mode} mode: F(Δr) / MAE, 1 % lens, 30 % vignetting, flat",
                          "<= 1 SE", f"max {np.nanmax(z):.2f} / {dmae:.2f} SE",
                          bool(max(np.nanmax(z), dmae) <= 1.0)))
    tab = table("Flat field through the 1 % lens: frames vs points mode (mini twin)",
                ["camera.apply", "F_norm / undistorted render, median over rings",
                 "max |ΔF_norm|/SE, vignetted + flat vs uniform light", "|ΔMAE|/SE, same"],
                rows, notes=f"{frames} frames, true lens; the vignetted render with its flat "
                "field against the uniform-light render through the same lens, analysed "
                "the same way. The twin's lens render resamples the frame once (bilinear), "
                "frames mode a second time: each resampling lowers F_norm by ~5 %.")
    return [tab], tgs


def registration_part(work: Path) -> tuple[list, list]:
    from granlab.core.engine.registry import Registry
    from granlab.core.imaging.frames import open_frames, prepare_image
    from granlab.core.imaging.registration import measure_experiment, measure_registration

    shift, scale = (2.0, -1.5), 1.003
    exp = load_experiment(twin(work, "shifted", 3, {"fringe_shift_px": list(shift),
                                                    "fringe_scale": scale}))
    res = measure_experiment(exp, Registry(), frames=3)
    fixed = exp.model_copy(update={"camera": CameraBlock(
        fringe_shift_px=tuple(res["fringe_shift_px"]), fringe_scale=res["fringe_scale"])})
    src = open_frames(fixed, Registry())
    after = measure_registration([prepare_image(src.read(i), fixed) for i in range(3)], 0, 1)
    err = float(np.hypot(*(np.array(res["fringe_shift_px"]) - shift)))
    rows = [["true", *shift, scale], ["measured", *res["fringe_shift_px"], res["fringe_scale"]],
            ["left after correction", *after["fringe_shift_px"], after["fringe_scale"]]]
    tabs = [table("Fringe-channel registration (mini twin)", ["", "dx, px", "dy, px", "scale"],
                  rows, notes="3 frames, 3 x 3 tiles; phase correlation of the disk mask "
                  "with the fringe channel.")]
    tabs[0]["notes"] += f" Shift error {err:.3f} px."
    return tabs, []


def cost_part(repeats: int = 10) -> tuple[list, list]:
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    img8 = rng.integers(0, 255, (2900, 2900, 3), dtype=np.uint8)
    img32 = img8.astype(np.float32) / 255
    lens = radial_lens((2900, 2900), K1)
    t0 = time.thread_time()
    undistortion_maps(lens)
    t_map = time.thread_time() - t0

    def best(fn) -> float:
        return best_thread_ms(fn, repeats)

    t8 = best(lambda: undistort_image(img8, lens))
    t32 = best(lambda: undistort_image(img32, lens))
    gain = np.ones_like(img32)
    tflat = best(lambda: img32 * gain)
    x, y = rng.uniform(0, 2900, (2, 1715))
    tpts = best(lambda: undistort_points(lens, x, y))
    load = os.getloadavg()[0]
    pts = points_cost(repeats)
    cv2.setNumThreads(-1)
    rows = [["undistortion map (once per lens)", 1e3 * t_map],
            ["remap, 8-bit RGB frame", t8], ["remap, float32 RGB frame", t32],
            ["flat-field multiply, float32 RGB", tflat], ["undistort 1715 centres", tpts],
            *pts]
    tabs = [table("Cost per 2900 x 2900 frame (CPU, one thread)", ["operation", "ms"], rows,
                  notes=f"least thread CPU time of {repeats} runs, load average {load:.1f} "
                  "on 2 cores (wall times are longer under load); cv2.remap bilinear, "
                  "fixed-point maps; points mode: the mapping of one frame's tables.")]
    default = CameraBlock().apply
    t_det = pts[0][1] + pts[1][1]  # the detector's and fluctuation stage's tables
    cost = {"frames": t8, "points": t_det}
    tgs = [target(f"undistortion, 2900² frame, 1 thread (default: {default})", "<= 30 ms",
                  f"frames {t8:.0f} ms (8-bit), points {t_det:.0f} ms (detection, "
                  "fluctuations; the force step remaps)", cost[default] <= 30)]
    return tabs, tgs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames")
    ap.add_argument("--work", type=Path, default=None, help="keep the twins here")
    a = ap.parse_args()
    frames = 8 if a.quick else 20
    work = a.work or Path(tempfile.mkdtemp(prefix="granlab-camera-"))
    work.mkdir(parents=True, exist_ok=True)
    tabs, tgs = [], []
    for part in (cost_part, lambda: lens_part(work, frames)[:2],
                 lambda: flat_part(work, frames), lambda: registration_part(work),
                 lambda: force_part(K1, 2 if a.quick else 4),
                 lambda: pipeline_forces_part(work, run, twin, with_camera, K1)):
        t, g = part()
        tabs += t
        tgs += g
    # the page shows the targets only; every table is kept in the file under "details"
    rows = [[t["what"], t["target"], t["measured"], t["met"]] for t in tgs]
    short = table("Targets", ["what (twin)", "goal", "measured", "met"], rows,
                  notes="thread CPU time on a loaded shared machine; all tables in the JSON.")
    out = write_result("camera", "Camera corrections", None, [short],
                       data="twin (granlab-generated)")
    doc = json.loads(out.read_text())
    doc["details"] = tabs
    out.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
    for t in tabs:
        print(t["title"])
        for r in t["rows"]:
            print("  ", r)
    for g in tgs:
        print(g)


if __name__ == "__main__":
    main()
