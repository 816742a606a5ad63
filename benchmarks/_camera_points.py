"""Points mode (``camera.apply: points``) parts of bench_camera.py: forces on a distorted
lab-like frame and the per-frame cost of the coordinate mapping."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pandas as pd

from granlab.core.experiment import Experiment
from granlab.core.imaging.camera import (
    LensModel,
    distort_points,
    distortion_maps,
    undistort_image,
)
from granlab.core.imaging.pointmode import lens_jacobian, output_from_raw, tables_to_raw


def best_thread_ms(fn, repeats: int) -> float:
    """Least CPU time of this thread over ``repeats`` calls of ``fn`` (ms): a shared
    machine's load inflates wall time, not the work done."""
    times = []
    for _ in range(repeats):
        t = time.thread_time()
        fn()
        times.append(time.thread_time() - t)
    return 1e3 * min(times)


def _experiment(pixel_size_m: float) -> Experiment:
    return Experiment.model_validate({
        "name": "points", "geometry": {"kind": "none"}, "particles": {"diameters_m": [0.01]},
        "optics": {"pixel_size_m": pixel_size_m, "fringe_constant_n_per_m": 100.0,
                   "field": "dark"}, "timing": {"frame_interval_s": 1.0}})


def edge_lens(side: int, k1: float, rho: float) -> LensModel:
    """The lens of a 2900² frame with edge distortion ``k1`` (f = 1450 px), its principal
    point placed so that the centre of a ``side``² patch sits at ``rho`` of the
    half-width (along +x): the patch sees the lens as the frame's edge region does."""
    f = 1450.0
    c = 0.5 * (side - 1)
    return LensModel(size_px=(side, side), focal_px=(f, f), centre_px=(c - rho * f, c),
                     dist=(k1, 0.0, 0.0, 0.0, 0.0), source="bench")


def _beta_through(jac: np.ndarray, beta: np.ndarray, inverse: bool) -> np.ndarray:
    d = np.stack([np.cos(beta), -np.sin(beta)], axis=1)[:, :, None]
    v = (np.linalg.solve(jac, d) if inverse else jac @ d)[:, :, 0]
    return np.arctan2(-v[:, 1], v[:, 0])


def _solve(frame: dict, image: np.ndarray, x, y, r, beta) -> dict:
    from granlab.plugins.twin.lab import solve_lab_frame

    return solve_lab_frame({**frame, "image": image, "x_px": x, "y_px": y, "radius_px": r,
                            "beta": beta})


def force_part(k1: float, seeds: int = 3, rho: float = 0.9) -> tuple[list, list]:
    """Total force per disk and force angles on lab-like frames imaged through the edge
    region of a 1 % lens: the undistorted render, frames mode (remapped frame), points
    mode (raw frame, mapped coordinates and forces) and points mode without the force
    scaling by the local magnification."""
    from granlab.plugins.twin.lab import LabFrameSpec, disk_errors, lab_frame

    spec = LabFrameSpec()
    stats: dict[str, list] = {k: [] for k in ("ref", "frames", "points", "unscaled")}
    alpha_d: dict[str, list] = {"frames": [], "points": []}
    beta_raw_err, beta_map_err, scales = [], [], []
    for seed in range(seeds):
        fr = lab_frame(spec, seed)
        und = fr["image"].astype(np.float32) / (255.0 if fr["image"].dtype == np.uint8 else 1)
        side = und.shape[0]
        lens = edge_lens(side, k1, rho)
        mx, my = distortion_maps(lens, (side, side))
        raw = cv2.remap(und, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        x, y, r, beta = fr["x_px"], fr["y_px"], fr["radius_px"], fr["beta"]
        ref = _solve(fr, und, x, y, r, beta)
        frm = _solve(fr, undistort_image(raw, lens), x, y, r, beta)
        exp = _experiment(spec.pixel_size_m)
        cx, cy, cr, cth = exp.cell_coordinates(x, y)
        traj = pd.DataFrame({"frame": 0, "particle": np.arange(x.size), "x_px": x, "y_px": y,
                             "radius_px": r, "x": cx, "y": cy, "r": cr, "theta": cth,
                             "radius": r * spec.pixel_size_m})
        moved = tables_to_raw({"trajectories": traj}, lens)["trajectories"]
        d = fr["disk"]
        jac = lens_jacobian(lens, x[d], y[d])
        b_raw = _beta_through(jac, beta, inverse=False)  # the rim direction on the raw frame
        pts = _solve(fr, raw, moved["x_px"].to_numpy(), moved["y_px"].to_numpy(),
                     moved["radius_px"].to_numpy(), b_raw)
        part = pd.DataFrame({"frame": 0, "i": d, "j": -1, "beta": b_raw, "alpha": pts["alpha"],
                             "f": pts["f_side"], "f_side": pts["f_side"], "x_c": 0.0,
                             "y_c": 0.0})
        back = output_from_raw(part, {"trajectories": traj}, lens, exp)
        beta_raw_err.append(np.abs(np.angle(np.exp(1j * (b_raw - beta)))))
        beta_map_err.append(np.abs(np.angle(np.exp(1j * (back["beta"].to_numpy() - beta)))))
        scales.append(np.sqrt(np.abs(np.linalg.det(jac))))
        for key, res in (("ref", ref), ("frames", frm), ("unscaled", pts),
                         ("points", {**pts, "f_side": back["f_side"].to_numpy()})):
            stats[key].append(disk_errors(fr, res)["ratio"])
        for key, res in (("frames", frm), ("points", pts)):
            alpha_d[key].append(np.asarray(res["alpha"]) - np.asarray(ref["alpha"]))
    ratio = {k: np.concatenate(v) for k, v in stats.items()}
    rows = []
    labels = {"ref": "undistorted render", "frames": "frames mode (remapped frame)",
              "points": "points mode", "unscaled": "points mode, forces not scaled"}
    for key, label in labels.items():
        rel = ratio[key] / ratio["ref"] - 1
        da = np.concatenate(alpha_d[key]) if key in alpha_d else None
        rows.append([label, float(np.nanmedian(ratio[key]) - 1),
                     float(np.nanmedian(rel)) if key != "ref" else "",
                     float(np.nanmedian(np.abs(rel))) if key != "ref" else "",
                     float(np.degrees(np.sqrt(np.nanmean(da**2)))) if da is not None else ""])
    scale = np.concatenate(scales)
    notes = (f"{seeds} lab-like frames ({ratio['ref'].size} disks, 50 px, fringe orders "
             f"0.3-1) imaged through the lens of a 2900² frame with {abs(k1):.0%} edge "
             f"distortion, the disks at {rho - 0.1:.2f}-{min(rho + 0.1, 1):.2f} of the "
             f"half-width (local magnification {scale.min():.4f}-{scale.max():.4f}); "
             "photoelastic solver with the true contacts. Rim angles on the raw frame are "
             f"off by up to {np.degrees(np.concatenate(beta_raw_err)).max():.2f}°, after "
             f"the mapping back by {np.degrees(np.concatenate(beta_map_err)).max():.1e}°.")
    tab = {"title": "Points mode: forces at the frame edge (lab-like twin)",
           "columns": ["render / mode", "median bias of disk force", "median vs undistorted",
                       "median |vs undistorted|", "RMS Δα vs undistorted, °"],
           "rows": rows, "notes": notes}
    return [tab], []


def points_cost(repeats: int, n_disks: int = 1715) -> list[list]:
    """Least thread CPU time (ms) of the points-mode mapping for one 2900² frame of
    ``n_disks`` disks and 3 contacts per disk: the tables in, the detections and the
    contacts back."""
    from granlab.core.imaging.camera import radial_lens

    rng = np.random.default_rng(1)
    lens = radial_lens((2900, 2900), -0.01)
    exp = _experiment(2e-4)
    x, y = rng.uniform(100, 2800, (2, n_disks))
    r = np.full(n_disks, 25.0)
    cx, cy, cr, cth = exp.cell_coordinates(x, y)
    traj = pd.DataFrame({"frame": 0, "particle": np.arange(n_disks), "x_px": x, "y_px": y,
                         "radius_px": r, "x": cx, "y": cy, "r": cr, "theta": cth,
                         "radius": r * 2e-4})
    xd, yd = distort_points(lens, x, y)
    det = traj.assign(x_px=xd, y_px=yd)
    k = np.repeat(np.arange(n_disks), 3)
    con = pd.DataFrame({"frame": 0, "i": k, "j": -1, "beta": rng.uniform(-3, 3, k.size),
                        "alpha": 0.0, "f": 1.0, "f_n": 1.0, "f_t": 0.0, "x_c": 0.0,
                        "y_c": 0.0})

    def best(fn) -> float:
        return best_thread_ms(fn, repeats)

    t_in = best(lambda: tables_to_raw({"trajectories": traj}, lens))
    t_det = best(lambda: output_from_raw(det, {}, lens, exp))
    t_con = best(lambda: output_from_raw(con, {"trajectories": traj}, lens, exp))
    return [[f"points mode: {n_disks} disks to the raw frame", t_in],
            [f"points mode: {n_disks} detections back", t_det],
            [f"points mode: {k.size} contacts back", t_con]]


def _disk_forces(run_dir) -> pd.DataFrame:
    c = pd.read_parquet(run_dir / "contacts.parquet")
    t = pd.read_parquet(run_dir / "trajectories.parquet")
    tot = c.groupby(["frame", "i"])["f"].sum().rename("F").reset_index()
    return tot.merge(t[["frame", "particle", "x", "y"]], left_on=["frame", "i"],
                     right_on=["frame", "particle"])


def _pipeline_runs(work, run, twin, with_camera, k1: float, frames: int, seed: int) -> dict:
    import granlab.plugins.force_solver as fs

    tag = f"{frames}-{seed}"
    clean = twin(work, f"forces-clean-{tag}", frames, None, seed=seed)
    bent = twin(work, f"forces-bent-{tag}", frames, {"edge_distortion": k1}, seed=seed)
    dirs = {"undistorted render": run(work, clean, f"forces-clean-{tag}", "none", "forces")}
    for mode in ("frames", "points"):
        exp = with_camera(bent, f"forces-{mode}-{tag}", {"lens": "truth/lens.json",
                                                         "apply": mode})
        dirs[f"{mode} mode"] = run(work, exp, f"forces-{mode}-{tag}", "none", "forces")
    exp = with_camera(bent, f"forces-raw-{tag}", {"lens": "truth/lens.json",
                                                  "apply": "points"})
    fs.PhotoelasticSolver.lens_aware = True  # this run only: the solver on raw frames
    try:
        dirs["points mode, solver on raw frames"] = run(work, exp, f"forces-raw-{tag}",
                                                        "none", "forces")
    finally:
        fs.PhotoelasticSolver.lens_aware = False
    return dirs


def _ratios(ref: pd.DataFrame, d) -> np.ndarray:
    m, out = _disk_forces(d), []
    for f in sorted(ref["frame"].unique()):
        a, b = ref[ref["frame"] == f], m[m["frame"] == f]
        dist, j = cKDTree_query(a, b)
        ok = (dist < 2e-4) & (a["F"].to_numpy()[j] > 0.5)
        out.append(b["F"].to_numpy()[ok] / a["F"].to_numpy()[j[ok]])
    return np.concatenate(out)


def pipeline_forces_part(work, run, twin, with_camera, k1: float, frames: int = 2,
                         seeds: tuple[int, ...] = (3, 4)) -> tuple[list, list]:
    """Forces through the pipeline (detection, tracking, photoelastic solver) on mini
    twins rendered with and without the lens: frames mode, points mode (the solver gets
    remapped frames, the default) and points mode with the solver made lens-aware (raw
    frames for it too). Per-disk total force against the undistorted render's run,
    disks matched by cell position (within 1 px) and loaded there (Σf > 0.5 N)."""
    per: dict[str, list] = {}
    for seed in seeds:
        dirs = _pipeline_runs(work, run, twin, with_camera, k1, frames, seed)
        ref = _disk_forces(dirs["undistorted render"])
        for label, d in dirs.items():
            c = pd.read_parquet(d / "contacts.parquet")
            r = _ratios(ref, d) if label != "undistorted render" else np.ones(0)
            per.setdefault(label, []).append((len(c), float(np.mean(c["method"] == "fringe")),
                                              r))
    rows = []
    for label, runs in per.items():
        r = np.concatenate([x[2] for x in runs])
        rows.append([label, sum(x[0] for x in runs), float(np.mean([x[1] for x in runs])),
                     r.size or "", float(np.median(r) - 1) if r.size else "",
                     *[float(np.median(np.abs(x[2] - 1))) if x[2].size else ""
                       for x in runs]])
    tab = {"title": "Forces through the pipeline: frames vs points mode (mini twin)",
           "columns": ["render / mode", "contacts", "fringe fits", "disks matched",
                       "median disk force vs undistorted",
                       *[f"median |vs undistorted|, seed {s}" for s in seeds]],
           "rows": rows,
           "notes": f"{len(seeds)} twins of {frames} frames, 1262 x 1262 px, 1 % lens (true "
                    "lens), photoelastic solver with its defaults; per-disk Σf against the "
                    "undistorted render's run; 'fringe fits': share of contacts whose force "
                    "comes from the fringe fit."}
    return [tab], []


def cKDTree_query(a: pd.DataFrame, b: pd.DataFrame):
    from scipy.spatial import cKDTree

    return cKDTree(a[["x", "y"]].to_numpy()).query(b[["x", "y"]].to_numpy())
