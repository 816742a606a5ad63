"""``granlab calibrate``: f_sigma and the G^2-to-force constant from known loads.

Input: an experiment directory whose frames show disks under known diametric loads
and a loads table (``truth/loads.parquet`` of ``granlab synth --calibration``, or a
lab's CSV/Parquet with columns frame, x_px, y_px, radius_px, force_n, beta_rad and
optionally size_class). For every disk the reduced force ft of the diametric pair is
fitted with the photoelastic solver (alpha free, balance enforced); then
``f_sigma = F / (ft * pixel_size)`` and ``g2_per_load = mean G^2 / scale^2 / (ft / 2R)``,
each summarised per size class by its median and a 95 % bootstrap interval (with the
class's ``diameter_m`` when the loads table has that column). The force solvers use
the constants of each disk's size class (:func:`disk_constants`), falling back to the
file's global values.
"""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np
import pandas as pd

from granlab.core.errors import DataError

from .frame import crop_disk
from .gsq import disk_g2_stats
from .solver import SolverSettings, pack_batch, solve_batch


def calibrate_disks(crops, radius_px, fracs, betas, force_n, pixel_size_m,
                    dark: bool = True, rim_frac: float = 0.1,
                    blur_px: float = 0.0) -> pd.DataFrame:
    """Per-disk f_sigma (N/m) and G^2 per unit load from diametric-load crops.

    ``blur_px``: standard deviation (px) of the optics blur modelled in the fit
    (``optics.blur_px`` of the calibration experiment; 0 = none).
    """
    bl = [np.array([b, b + np.pi]) for b in betas]
    batch = pack_batch(crops, np.asarray(radius_px, float), np.asarray(fracs, float), bl,
                       rim_frac)
    out = solve_batch(batch, SolverSettings(dark=dark, blur_px=float(blur_px)))
    rows = []
    for i in range(len(crops)):
        ft = float(out["ft"][i, :2].mean())
        m, _ = disk_g2_stats(np.nan_to_num(crops[i]), float(radius_px[i]), tuple(fracs[i]),
                             bl[i], rim_frac)
        load = ft / (2.0 * radius_px[i])
        rows.append({"f_sigma_n_per_m": force_n[i] / (ft * pixel_size_m) if ft > 0 else np.nan,
                     "g2_per_load": m / max(out["scale"][i], 1e-6) ** 2 / load if ft > 0
                     else np.nan, "residual": float(out["residual"][i]), "load": load})
    return pd.DataFrame(rows)


def _interval(v: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (np.nan, np.nan, np.nan)
    rng = np.random.default_rng(seed)
    boots = np.median(rng.choice(v, (500, v.size)), axis=1)
    return float(np.median(v)), float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))


def summarise(per_disk: pd.DataFrame, max_residual: float = 0.3,
              max_load: float = 1.5) -> dict:
    """Per size class medians and 95 % intervals; G^2 only at moderate load (linear)."""
    out = {"size_classes": {}}
    good = per_disk[per_disk["residual"] <= max_residual]
    for sc, g in good.groupby("size_class"):
        fs = _interval(g["f_sigma_n_per_m"].to_numpy())
        g2 = _interval(g.loc[g["load"] <= max_load, "g2_per_load"].to_numpy())
        entry = {"diameter_m": float(g["diameter_m"].median())} if "diameter_m" in g else {}
        out["size_classes"][str(int(sc))] = {
            **entry, "radius_px": float(g["radius_px"].median()), "n_disks": int(len(g)),
            "f_sigma_n_per_m": fs[0], "f_sigma_ci95": [fs[1], fs[2]],
            "g2_per_load": g2[0], "g2_per_load_ci95": [g2[1], g2[2]]}
    all_fs = _interval(good["f_sigma_n_per_m"].to_numpy())
    all_g2 = _interval(good.loc[good["load"] <= max_load, "g2_per_load"].to_numpy())
    out.update({"f_sigma_n_per_m": all_fs[0], "f_sigma_ci95": [all_fs[1], all_fs[2]],
                "g2_per_load": all_g2[0], "g2_per_load_ci95": [all_g2[1], all_g2[2]],
                "n_disks": int(len(good)), "n_rejected": int(len(per_disk) - len(good)),
                "g2_units": "mean G2 / scale^2 per unit (sum ft)/(2R), ft = f/(f_sigma s)"})
    return out


def size_entries(cal: dict, diameters_m) -> dict[int, dict]:
    """The calibration entry of each size class of an experiment.

    ``cal`` is a calibration dict (:func:`summarise`); ``diameters_m`` the experiment's
    ``particles.diameters_m`` (the index of a diameter is the ``size_class`` of the
    trajectories). An entry that records ``diameter_m`` is matched to the experiment
    diameter nearest to it (within 5 %); an entry without it by its size-class index.
    Returns {size class index: entry}; classes without an entry are left out.
    """
    entries = (cal or {}).get("size_classes") or {}
    diam = [float(d) for d in (diameters_m or [])]
    out: dict[int, dict] = {}
    for key, entry in entries.items():
        if not isinstance(entry, dict):
            continue
        d = entry.get("diameter_m")
        if d and diam:
            k = int(np.argmin([abs(x - float(d)) for x in diam]))
            if abs(diam[k] - float(d)) <= 0.05 * diam[k]:
                out[k] = entry
        elif str(key).lstrip("-").isdigit():
            out.setdefault(int(key), entry)
    return out


def _finite(v) -> float:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return v if np.isfinite(v) and v > 0 else float("nan")


def disk_constants(cal: dict, diameters_m, size_class, name: str) -> np.ndarray:
    """Per-disk calibration constant ``name`` (``f_sigma_n_per_m`` or ``g2_per_load``).

    The constant of each disk's size class (:func:`size_entries`), else the file's
    global value; NaN where neither is a positive finite number.
    """
    sc = np.asarray(size_class, dtype=float).ravel()
    glob = _finite((cal or {}).get(name))
    per = {k: _finite(e.get(name)) for k, e in size_entries(cal, diameters_m).items()}
    out = np.full(sc.size, glob)
    for k, v in per.items():
        if np.isfinite(v):
            out[sc == k] = v
    return out


def _read_loads(path: Path) -> pd.DataFrame:
    df = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    need = {"frame", "x_px", "y_px", "radius_px", "force_n", "beta_rad"}
    if need - set(df.columns):
        raise DataError(f"loads table lacks columns {sorted(need - set(df.columns))}",
                        path=str(path))
    if "size_class" not in df:
        df["size_class"] = 0
    return df


@click.command("calibrate")
@click.argument("experiment_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--loads", "loads_path", type=click.Path(exists=True), default=None,
              help="loads table (default: EXPERIMENT_DIR/truth/loads.parquet)")
@click.option("--out", "out_path", type=click.Path(), default=None,
              help="output JSON (default: EXPERIMENT_DIR/calibration.json)")
def calibrate_command(experiment_dir, loads_path, out_path):
    """Fit f_sigma and the G2-to-force constant per disk size from known loads."""
    from granlab.core.engine.registry import Registry, make_plugin_manager
    from granlab.core.experiment import load_experiment
    from granlab.core.imaging.frames import open_frames, prepare_image

    exp = load_experiment(experiment_dir)
    loads = _read_loads(Path(loads_path) if loads_path else exp.resolve("truth/loads.parquet"))
    source = open_frames(exp, Registry(make_plugin_manager()))
    chan = {"red": 0, "green": 1, "blue": 2}.get(exp.optics.fringe_channel, 1)
    crops, fracs = [], []
    for row in loads.itertuples():
        img = prepare_image(source.read(int(row.frame)), exp, undistort=True)  # loads: cell px
        img = img[:, :, chan].astype(float)
        c, fr = crop_disk(img, row.x_px, row.y_px, row.radius_px)
        crops.append(c)
        fracs.append(fr)
    per = calibrate_disks(crops, loads["radius_px"].to_numpy(), fracs,
                          loads["beta_rad"].to_numpy(), loads["force_n"].to_numpy(),
                          exp.optics.pixel_size_m, exp.optics.field == "dark",
                          blur_px=float(exp.optics.blur_px or 0.0))
    per["size_class"] = loads["size_class"].to_numpy()
    per["radius_px"] = loads["radius_px"].to_numpy()
    if "diameter_m" in loads:
        per["diameter_m"] = loads["diameter_m"].to_numpy()
    result = summarise(per)
    out = Path(out_path) if out_path else Path(experiment_dir) / "calibration.json"
    out.write_text(json.dumps(result, indent=2))
    click.echo(f"f_sigma = {result['f_sigma_n_per_m']:.4g} N/m "
               f"[{result['f_sigma_ci95'][0]:.4g}, {result['f_sigma_ci95'][1]:.4g}]; "
               f"written {out} (point optics.calibration at it)")
