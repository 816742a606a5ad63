"""Forces on lab-like twin renders: bias and scatter per decade of fringe order and per
disk size, and the CPU time per disk by size (with and without resampling).

Frames of separate disks with known balanced loads (granlab.plugins.twin.lab), drawn in
the look of lab recordings (one grayscale fringe channel, uneven illumination, blur,
noise, 8-bit JPEG at quality 90), solved by the photoelastic solver with the true
contacts given. Twin-only: the renders come from granlab's own forward model.

    python benchmarks/bench_forces_lab.py [--seeds 2] [--sizes 40,50,100,150] [--blur auto]

Writes benchmarks/results/forces_lab.json and docs/img/forces_lab.png. CPU times are
process CPU time (time.process_time) with one numba / BLAS thread.
"""

from __future__ import annotations

import os

for _v in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from granlab.plugins.force_solver.options import BLUR_DEFAULT, RESAMPLE_DEFAULT_PX  # noqa: E402
from granlab.plugins.force_solver.passes import frame_settings  # noqa: E402
from granlab.plugins.twin.lab import (  # noqa: E402
    FRINGE_DECADES,
    LabFrameSpec,
    disk_errors,
    lab_frame,
    solve_lab_frame,
    summarize,
    with_look,
)

ROOT = Path(__file__).resolve().parents[1]


def accuracy_cells(sizes, decades, seeds: int, grid: int, resample, blur) -> list[dict]:
    """Per (size, decade): the concatenated :func:`disk_errors` of ``seeds`` frames solved
    with the solver's ``blur_px`` = ``blur`` (a width in px or ``"auto"``), and the
    blur modelled in each frame's fit (px)."""
    settings = frame_settings(None, blur_px=blur)
    cells = []
    for d in sizes:
        for lo, hi in decades:
            spec = LabFrameSpec(diameter_px=float(d), fringe_orders=(lo, hi), grid=grid)
            errs, blurs = [], []
            for fr in (lab_frame(spec, s) for s in range(seeds)):
                res = solve_lab_frame(fr, resample, settings)
                errs.append(disk_errors(fr, res))
                blurs.append(res["blur_px"])
            cells.append({"diameter_px": d, "decade": (lo, hi), "blur_px": blurs, "errors": {
                k: np.concatenate([e[k] for e in errs]) for k in errs[0]}})
            print(f"  blur {blur}: {d:>4} px  {lo:g}-{hi:g}: "
                  f"{summarize(cells[-1]['errors'])}, blur {blurs}", flush=True)
    return cells


def blur_rows(fixed: list[dict], auto: list[dict]) -> list[list]:
    """Per cell: converged, median bias and converged-but-wrong without the blur
    modelled and with it measured (``blur_px: auto``), and the median measured blur."""
    rows = []
    for a, b in zip(fixed, auto):
        sa, sb = summarize(a["errors"]), summarize(b["errors"])
        rows.append([a["diameter_px"], f"{a['decade'][0]:g}-{a['decade'][1]:g}",
                     _r(sa["converged"], 3), _r(sb["converged"], 3),
                     _r(sa["median_bias"]), _r(sb["median_bias"]),
                     _r(sa["converged_wrong"], 3), _r(sb["converged_wrong"], 3),
                     _r(np.median(b["blur_px"]), 2)])
    return rows


def cpu_per_disk(sizes, resample, grid: int, settings, contacts: int = 4, reps: int = 3
                 ) -> tuple[dict, dict]:
    """Median over ``reps`` of the CPU s per disk by size at ``contacts`` contacts per disk
    (0.3-1 fringe orders): (resampled with ``resample``, at the recorded resolution).
    Each frame is solved once untimed first (one-off costs: the kernel's G^2 law per
    radius), then the two modes are timed interleaved."""
    frames = {d: lab_frame(LabFrameSpec(diameter_px=float(d), fringe_orders=(0.3, 1.0),
                                        grid=grid, contacts=(contacts, contacts)), 100)
              for d in sizes}
    modes = (resample, None) if resample else (None,)
    for fr in frames.values():
        for m in modes:
            solve_lab_frame(fr, m, settings)
    times = {m: {d: [] for d in sizes} for m in modes}
    for _ in range(reps):
        for d, fr in frames.items():
            for m in modes:
                times[m][d].append(solve_lab_frame(fr, m, settings)["cpu_s"] / fr["x_px"].size)
    med = {m: {d: float(np.median(v)) for d, v in t.items()} for m, t in times.items()}
    for d in sizes:
        print(f"  CPU {d:>4} px: " + ", ".join(f"resample={m}: {1e3 * med[m][d]:.1f} ms"
                                             for m in modes), flush=True)
    return med[modes[0]], med[None]


def target_sweep(targets_px, diameter: float, grid: int, settings, reps: int = 2
                 ) -> list[list]:
    """Accuracy and CPU per disk of ``diameter``-px disks fitted at each resample target
    (None: recorded resolution), for 0.1-0.3 and 1-3 fringe orders."""
    rows = []
    for lo, hi in ((0.1, 0.3), (1.0, 3.0)):
        fr = lab_frame(LabFrameSpec(diameter_px=diameter, fringe_orders=(lo, hi), grid=grid,
                                    contacts=(4, 4)), 200)
        for t in targets_px:
            res = solve_lab_frame(fr, t, settings)
            cpu = np.median([solve_lab_frame(fr, t, settings)["cpu_s"] for _ in range(reps)])
            s = summarize(disk_errors(fr, res))
            rows.append([t if t else "recorded", f"{lo:g}-{hi:g}", _r(s["converged"]),
                         _r(s["median_bias"]), _r(s["scatter"]), _r(s["contact_error"]),
                         _r(1e3 * cpu / fr["x_px"].size, 2)])
            print(f"  sweep {diameter} px -> {t}: {rows[-1]}", flush=True)
    return rows


def look_rows(seeds: int, grid: int, resample, settings) -> list[list]:
    """Effect of each lab-look option at 50 px (0.1-1 fringe orders), and of modelling
    the optics blur in the fit at 1-3 orders."""
    base = LabFrameSpec(diameter_px=50.0, fringe_orders=(0.1, 1.0), grid=grid)
    dense = replace(base, fringe_orders=(1.0, 3.0))
    given = frame_settings(None, blur_px=base.render.blur_sigma_px)
    looks = [("lab look (gray, JPEG 90, light fall-off)", base, None),
             ("no JPEG", with_look(base, jpeg_quality=0), None),
             ("even light", with_look(base, illumination=0.0, illumination_tilt=0.0), None),
             ("camera gamma 2.2, not undone", with_look(base, camera_gamma=2.2), None),
             ("JPEG quality 70", with_look(base, jpeg_quality=70), None),
             ("lab look, blur not modelled (blur_px 0)", dense, frame_settings(None,
                                                                             blur_px=0.0)),
             ("lab look, blur measured (blur_px auto)", dense, frame_settings(
                 None, blur_px="auto")),
             ("lab look, the render's blur given (blur_px 0.8)", dense, given)]
    rows = []
    for name, spec, how in looks:
        errs = [disk_errors(fr, solve_lab_frame(fr, resample, how or settings))
                for fr in (lab_frame(spec, s) for s in range(seeds))]
        s = summarize({k: np.concatenate([e[k] for e in errs]) for k in errs[0]})
        lo, hi = spec.fringe_orders
        rows.append([name, f"{lo:g}-{hi:g}", s["n"], _r(s["converged"]), _r(s["median_bias"]),
                     _r(s["scatter"]), _r(s["contact_error"])])
        print(f"  look {name} {lo:g}-{hi:g}: {s}", flush=True)
    return rows


def _r(v, nd=4):
    return None if v is None or not np.isfinite(v) else round(float(v), nd)


def _summary_row(label, errors) -> list:
    s = summarize(errors)
    return label + [s["n"], _r(s["converged"]), _r(s["median_bias"]), _r(s["scatter"]),
                    _r(s["contact_error"]), _r(s["converged_wrong"])]


def pooled(cells, decade) -> dict:
    sel = [c["errors"] for c in cells if c["decade"] == decade]
    return {k: np.concatenate([e[k] for e in sel]) for k in sel[0]}


def targets(cells, cpu) -> list[dict]:
    weak = summarize(pooled(cells, FRINGE_DECADES[0]))
    strong = [summarize(pooled(cells, d)) for d in FRINGE_DECADES[2:]]
    out = [{"what": "median bias at 0.02-0.1 fringe orders", "target": "<= 10 %",
            "measured": f"{100 * weak['median_bias']:+.1f} %",
            "met": bool(abs(weak["median_bias"]) <= 0.10)},
           {"what": "converged-but-wrong (> 25 % off) at 0.02-0.1 fringe orders",
            "target": "<= 2 %", "measured": f"{100 * weak['converged_wrong']:.1f} %",
            "met": bool(weak["converged_wrong"] <= 0.02)},
           {"what": "median contact error at >= 0.3 fringe orders (noisy)",
            "target": "<= 2 %",
            "measured": " / ".join(f"{100 * s['contact_error']:.1f} %" for s in strong),
            "met": bool(all(s["contact_error"] <= 0.02 for s in strong))},
           {"what": "converged at >= 0.3 fringe orders", "target": ">= 0.95",
            "measured": " / ".join(f"{s['converged']:.3f}" for s in strong),
            "met": bool(all(s["converged"] >= 0.95 for s in strong))}]
    if 50 in cpu and 150 in cpu:
        ratio = cpu[150] / cpu[50]
        out.append({"what": "CPU per 150-px disk / per 50-px disk (4 contacts)",
                    "target": "<= 2", "measured": f"{ratio:.2f}", "met": bool(ratio <= 2.0)})
    return out


def figure(cells, cpu_fit, cpu_native, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    sizes = sorted({c["diameter_px"] for c in cells})
    for j, d in enumerate(sizes):
        xs, ys, es = [], [], []
        for i, dec in enumerate(FRINGE_DECADES):
            c = [c for c in cells if c["diameter_px"] == d and c["decade"] == dec]
            if not c:
                continue
            s = summarize(c[0]["errors"])
            xs.append(i + 0.08 * (j - len(sizes) / 2))
            ys.append(100 * s["median_bias"])
            es.append(100 * s["scatter"])
        a1.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label=f"{d} px")
    a1.axhline(0, color="k", lw=0.6)
    a1.set_xticks(range(len(FRINGE_DECADES)),
                  [f"{lo:g}-{hi:g}" for lo, hi in FRINGE_DECADES])
    a1.set_xlabel("centre fringe order")
    a1.set_ylabel("median bias of the disk's total force (%)\n(bars: robust scatter)")
    a1.set_yscale("symlog", linthresh=10)
    a1.legend(title="diameter")
    a1.set_title("Lab-like twin renders (gray, JPEG 90)")
    ds = sorted(cpu_fit)
    a2.plot(ds, [1e3 * cpu_fit[d] for d in ds], "o-", label="resampled (default)")
    dn = sorted(cpu_native)
    a2.plot(dn, [1e3 * cpu_native[d] for d in dn], "s--", label="recorded resolution")
    a2.set_yscale("log")
    a2.set_xlabel("disk diameter (px)")
    a2.set_ylabel("CPU per disk, 4 contacts (ms)")
    a2.legend()
    a2.set_title("Cost per disk (one thread)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=2, help="frames per size and decade")
    p.add_argument("--grid", type=int, default=3, help="disks per row/column of a frame")
    p.add_argument("--sizes", default="40,50,100,150", help="disk diameters, px")
    p.add_argument("--resample", type=float, default=RESAMPLE_DEFAULT_PX,
                   help="resample_diameter_px of the solve (0: off)")
    p.add_argument("--blur", default=BLUR_DEFAULT,
                   help="blur_px of the solve (px, or auto: measured per frame; default the "
                        "stage's); the cells are also solved with the other of 0 / auto")
    p.add_argument("--sweep", default="0,40,50,64,80,100",
                   help="resample targets (px; 0: recorded resolution) tried on the largest "
                        "size; empty: no sweep")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "forces_lab.json"))
    p.add_argument("--figure", default=str(ROOT / "docs" / "img" / "forces_lab.png"))
    a = p.parse_args(argv)
    sizes = [int(s) for s in a.sizes.split(",")]
    resample = a.resample or None
    # warm-up: compile the kernels before any timing
    settings = frame_settings(None, blur_px=a.blur)
    solve_lab_frame(lab_frame(LabFrameSpec(diameter_px=40.0, grid=1), 0), resample, settings)
    other = 0.0 if a.blur == "auto" else "auto"
    cells = accuracy_cells(sizes, FRINGE_DECADES, a.seeds, a.grid, resample, a.blur)
    alt = accuracy_cells(sizes, FRINGE_DECADES, a.seeds, a.grid, resample, other)
    fixed, auto = (alt, cells) if a.blur == "auto" else (cells, alt)
    cpu_fit, cpu_native = cpu_per_disk(sizes, resample, a.grid, settings)
    sweep = target_sweep([float(t) or None for t in a.sweep.split(",") if t.strip()],
                         float(max(sizes)), a.grid, settings) if a.sweep.strip() else []
    cols = ["diameter (px)", "fringe orders", "disks", "converged", "median bias",
            "scatter", "median contact error", "converged but > 25 % off"]
    rows = [_summary_row([c["diameter_px"], f"{c['decade'][0]:g}-{c['decade'][1]:g}"],
                         c["errors"]) for c in cells]
    pool = [_summary_row(["all", f"{lo:g}-{hi:g}"], pooled(cells, (lo, hi)))
            for lo, hi in FRINGE_DECADES]
    tables = [
        {"title": "Force accuracy per disk size and decade of centre fringe order",
         "columns": cols, "rows": rows,
         "notes": ("bias and scatter (1.4826 MAD) of fitted / true total contact force per "
                   "disk; contact error: median |f - f_true| / the disk's mean true force; "
                   f"{a.seeds} frames of {a.grid}x{a.grid} disks with 2-6 contacts per cell, "
                   f"resample_diameter_px = {resample}, blur_px = {a.blur}")},
        {"title": "Force accuracy per decade of fringe order, all sizes", "columns": cols,
         "rows": pool, "notes": "the cells above pooled over the disk sizes"},
        {"title": "CPU time per disk by size (4 contacts, 0.3-1 fringe orders)",
         "columns": ["diameter (px)", "CPU per disk, resampled (ms)",
                     "CPU per disk, recorded resolution (ms)", "ratio to 50 px, resampled"],
         "rows": [[d, _r(1e3 * cpu_fit[d], 2), _r(1e3 * cpu_native[d], 2),
                   _r(cpu_fit[d] / cpu_fit[50], 3) if 50 in cpu_fit else None]
                  for d in sizes],
         "notes": (f"time.process_time of solve_frame per disk, one thread, {a.grid ** 2} "
                   f"disks per size; resampled: resample_diameter_px = {resample}")},
        {"title": f"Resample target on {max(sizes)}-px disks (4 contacts)",
         "columns": ["fit diameter (px)", "fringe orders", "converged", "median bias",
                     "scatter", "median contact error", "CPU per disk (ms)"],
         "rows": sweep,
         "notes": "one frame per row group, the same disks at every target; CPU: median of "
                  "2 timed solves after an untimed one"},
        {"title": "Optics blur not modelled (blur_px 0) vs measured per frame (auto)",
         "columns": ["diameter (px)", "fringe orders", "converged, 0", "converged, auto",
                     "median bias, 0", "median bias, auto", "converged but > 25 % off, 0",
                     "converged but > 25 % off, auto", "measured blur (px)"],
         "rows": blur_rows(fixed, auto),
         "notes": "the cells of the first table solved both ways in this run; render blur "
                  "0.8 px (measured: the effective width of the fit grid, with "
                  "resampling's area averaging, in recorded px; median over the frames)"},
        {"title": "Effect of the lab-look options and of the blur model (50 px)",
         "columns": ["look", "fringe orders", "disks", "converged", "median bias", "scatter",
                     "median contact error"],
         "rows": look_rows(a.seeds, a.grid, resample, settings),
         "notes": "each row changes one render option of the lab look (blur_px the "
                  f"solver's default, {a.blur}), or, at 1-3 orders, sets how the render's "
                  "0.8 px blur is modelled"},
    ]
    figure(cells, cpu_fit, cpu_native, Path(a.figure))
    fig_rel = os.path.relpath(a.figure, ROOT)
    record = {"benchmark": "forces_lab", "title": "Forces on lab-like twin renders",
              "command": "python benchmarks/bench_forces_lab.py " + " ".join(
                  sys.argv[1:] if argv is None else argv),
              "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d"),
              "machine": f"{os.cpu_count()}-core {platform.machine()}, {platform.system()}, "
                         f"Python {platform.python_version()}",
              "data": "twin (granlab-generated)", "tables": tables, "figures": [fig_rel],
              "targets": targets(cells, cpu_fit)}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=1))
    print(json.dumps(record["targets"], indent=1))


if __name__ == "__main__":
    main()
