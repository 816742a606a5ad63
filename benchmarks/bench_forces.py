"""Benchmark of the photoelastic force solver (issue 5).

Kernel-rendered disks at 50 px per diameter, 2–6 contacts, |alpha| <= 0.4 rad, forces
in balance; noise-free and with the twin's default optics (blur 0.8 px, noise 0.015;
the solver models the blur, ``blur_px`` 0.8, unless stated). Measures granlab's
`photoelastic` solver (one core; times are CPU seconds of this process), the `gsquared`
estimate, and pepe-granular 1.2.9 on the same disks in the same run (``PEPE_PYTHON``: its
interpreter, default this one). One clock for both: CPU time of a single-threaded process.
pepe runs at its defaults and with its angle/force box opened and its budget raised, and
is compared at its most accurate settings, on disks of an exact integer radius (pepe takes
the radius as an integer). The convention mapping (pepe's beta = granlab's beta + pi/2,
alpha = -alpha) was checked with pepe's own renderer (``genSyntheticResponse``) on the true
forces of three test disks: correlation with granlab's render >= 0.999, mean ratio 1.00;
pepe's larger errors are its optimiser's, not the model's.
Convergence is checked against the truth on several seeds: the fraction of converged
disks with a force off by more than 10 %, and of right disks flagged unconverged.

    OPENBLAS_NUM_THREADS=1 NUMBA_NUM_THREADS=1 python benchmarks/bench_forces.py \
        [--n 40] [--n-pepe 8] [--seeds 1,11,3,5,7] [--json out.json] \
        [--settings '{"n_restarts": 12, "restart_noise_factor": 0}']

``--settings``: SolverSettings fields (JSON) overriding the defaults in every granlab solve.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from granlab.plugins.force_solver import PhotoelasticSolver
from granlab.plugins.force_solver.gsq import g2_initial_guess
from granlab.plugins.force_solver.solver import SolverSettings, pack_batch, solve_batch
from granlab.plugins.force_solver.synthetic import synthetic_disks

S, FS = 2e-4, 250.0
# pepe-granular 1.2.9 (``pip install pepe-granular==1.2.9 lmfit``); its image I/O and
# masking extras (rawpy, alphashape, scikit-image, ...) are not used by forceOptimize and
# are stubbed in the worker when missing. PEPE_PYTHONPATH: where lmfit lives if not in
# the interpreter's site-packages.
PEPE_PY = os.environ.get("PEPE_PYTHON", sys.executable)
ONE_THREAD = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                               "NUMBA_NUM_THREADS")}

PEPE_WORKER = r'''
import json, re, sys, time, types
import numpy as np
for _ in range(40):  # stub the optional extras pepe imports at package level
    try:
        from pepe.analysis import forceOptimize
        break
    except ImportError as exc:
        m = re.match(r"cannot import name '(\w+)' from '([\w.]+)'", str(exc))
        if m and not m.group(2).startswith("pepe"):
            setattr(sys.modules[m.group(2)], m.group(1), types.ModuleType(m.group(1)))
            continue
        if not exc.name or exc.name.split(".")[0] in ("pepe", "lmfit"):
            raise
        sys.modules[exc.name] = types.ModuleType(exc.name)
d = np.load(sys.argv[1], allow_pickle=True)
variants = json.loads(sys.argv[3])
out = {}
for name, kw in variants.items():
    if "alphaBounds" in kw:
        kw["alphaBounds"] = tuple(kw["alphaBounds"])
    if "forceBounds" in kw:
        kw["forceBounds"] = tuple(kw["forceBounds"])
    fs_, as_, ts = [], [], []
    for i in [0] + list(range(len(d["crops"]))):  # the first call compiles pepe's numba code
        img = d["crops"][i]; r = float(d["radius"][i]); fx, fy = d["frac"][i]
        h = (img.shape[0] - 1) / 2
        beta_p = d["beta"][i] + np.pi / 2          # granlab beta -> pepe beta
        f0 = d["guess"][i]
        t = time.process_time()
        f, b, a, res = forceOptimize(f0, beta_p, np.zeros_like(f0), r,
                                     np.array([h + fy, h + fx]), img, float(d["fs"]),
                                     1.0 / float(d["s"]), False, parametersToFit=["f", "a"],
                                     allowAddForces=False, allowRemoveForces=False, **kw)
        ts.append(time.process_time() - t)
        if len(ts) == 1:
            continue
        fs_.append(np.asarray(f, float).tolist()); as_.append((-np.asarray(a, float)).tolist())
    out[name] = {"f": fs_, "a": as_, "cpu_s": ts[1:]}
open(sys.argv[2], "w").write(json.dumps(out))
'''

#: pepe settings tried (forceOptimize keywords; Nelder-Mead, its documented default):
#: its defaults (each angle boxed to +-0.1 rad and each force to +-0.5 N about the guess),
#: then the box opened to the whole range (|alpha| <= pi/2: the true angles reach 0.4 rad;
#: forces 0-10 N) with a growing evaluation budget. The best of them (lowest median force
#: error) is the one compared.
PEPE_VARIANTS = {
    "defaults (box +-0.1 rad, 300 evals)": {},
    "open box, 300 evals": {"useTolerance": False, "alphaBounds": [-1.5708, 1.5708],
                            "forceBounds": [0.0, 10.0], "maxEvals": 300},
    "open box, 1000 evals": {"useTolerance": False, "alphaBounds": [-1.5708, 1.5708],
                             "forceBounds": [0.0, 10.0], "maxEvals": 1000},
    "open box, 3000 evals": {"useTolerance": False, "alphaBounds": [-1.5708, 1.5708],
                             "forceBounds": [0.0, 10.0], "maxEvals": 3000},
}


def integer_radius_disks(n: int, seed: int, noise: float = 0.0, blur_px: float = 0.0
                         ) -> list[dict]:
    """:func:`synthetic_disks` rendered again at the nearest integer radius (pepe takes
    the radius as an integer): both solvers then get the exact radius."""
    from granlab.core.imaging.photoelastic import DiskOptics, disk_model

    rng = np.random.default_rng(seed + 1000)
    out = []
    for d in synthetic_disks(n, seed=seed, pixel_size_m=S, f_sigma_n_per_m=FS):
        r = float(round(d["radius_px"]))
        img, inside = disk_model(r, S, d["beta"], d["alpha"], d["f"], FS,
                                 DiskOptics("dark", d["x0_frac"], d["y0_frac"],
                                            blur_px=blur_px))
        if noise > 0:
            img = np.where(inside, img + rng.normal(0.0, noise, img.shape), 0.0)
        out.append(dict(d, image=img, radius_px=r))
    return out


def _arrays(disks):
    crops = [d["image"] for d in disks]
    radii = np.array([d["radius_px"] for d in disks])
    fracs = np.array([[d["x0_frac"], d["y0_frac"]] for d in disks])
    betas = [d["beta"] for d in disks]
    return crops, radii, fracs, betas


def errors(disks, f_list, a_list):
    fe, ae = [], []
    for d, f, a in zip(disks, f_list, a_list):
        fe += list(np.abs(np.asarray(f) - d["f"]) / d["f"])
        ae += list(np.abs(np.asarray(a) - d["alpha"]))
    return float(np.median(fe)), float(np.median(ae))


RESTARTS = SolverSettings().n_restarts
MAX_RESIDUAL = PhotoelasticSolver.Options.model_fields["max_residual"].default
NOISY = {"noise": 0.015, "blur_px": 0.8}
_clock = time.process_time  # CPU time: the machine is shared
EXTRA: dict = {}  # SolverSettings overrides (--settings)


def run_granlab(disks, restarts=None, blur_px=0.0):
    crops, radii, fracs, betas = _arrays(disks)
    t0 = _clock()
    guess = g2_initial_guess(crops, radii, fracs, betas)[0]
    t_g2 = _clock() - t0
    batch = pack_batch(crops, radii, fracs, betas, 0.1, guess)
    t1 = _clock()
    kw = {"n_restarts": RESTARTS, **EXTRA}
    if restarts is not None:
        kw["n_restarts"] = restarts
    out = solve_batch(batch, SolverSettings(blur_px=blur_px, **kw))
    t_solve = _clock() - t1
    k = [len(b) for b in betas]
    f = [out["ft"][i, :k[i]] * FS * S for i in range(len(disks))]
    a = [out["alpha"][i, :k[i]] for i in range(len(disks))]
    g2f = [g * FS * S for g in guess]
    return {"f": f, "a": a, "g2_f": g2f, "t_total": t_g2 + (t1 - t0 - t_g2) + t_solve,
            "t_g2": t_g2, "t_solve": t_solve, "residual": out["residual"]}


def convergence(disks, g) -> dict:
    """Converged (residual <= the stage's max_residual) against the truth."""
    worst = np.array([np.max(np.abs(f - d["f"]) / d["f"]) for d, f in zip(disks, g["f"])])
    conv = g["residual"] <= MAX_RESIDUAL
    right = worst <= 0.10
    return {"converged_fraction": float(conv.mean()),
            "converged_but_wrong_fraction": float((conv & ~right).mean()),
            "right_but_flagged_fraction": float((right & ~conv).mean())}


def per_seed(n, seeds, kw, blur_px) -> dict:
    out = {}
    for seed in seeds:
        disks = synthetic_disks(n, seed=seed, pixel_size_m=S, f_sigma_n_per_m=FS, **kw)
        g = run_granlab(disks, blur_px=blur_px)
        out[str(seed)] = {**convergence(disks, g), "ms_per_disk": 1e3 * g["t_total"] / n}
    conv = [v["converged_fraction"] for v in out.values()]
    return {"per_seed": out, "mean_converged": float(np.mean(conv)),
            "min_converged": float(np.min(conv))}


def _warm():
    """Compile (load the numba cache) of the plain and the blurred solve, and build the
    G^2 curves of every radius used."""
    from granlab.plugins.force_solver.gsq import model_g2_curve

    for r in range(22, 29):
        model_g2_curve(r, "dark", 0.1)
    run_granlab(synthetic_disks(2, seed=99, pixel_size_m=S, f_sigma_n_per_m=FS))
    # the blurred path loads its own kernels (the multi-start rescue): ~0.1 s once,
    # which would otherwise land in the first noisy timing (13 ms/disk on 8 disks)
    run_granlab(synthetic_disks(2, seed=99, pixel_size_m=S, f_sigma_n_per_m=FS, **NOISY),
                blur_px=NOISY["blur_px"])


def run_pepe(disks, guesses, variants=None):
    """pepe's forceOptimize on ``disks`` from ``guesses`` (N) for each settings variant,
    in a single-threaded child process; per variant: forces, angles, CPU s per disk."""
    crops, radii, fracs, betas = _arrays(disks)
    env = dict(os.environ, **ONE_THREAD)
    if os.environ.get("PEPE_PYTHONPATH"):
        env["PYTHONPATH"] = os.environ["PEPE_PYTHONPATH"]
    with tempfile.TemporaryDirectory() as tmp:
        inp, outp, worker = (Path(tmp) / n for n in ("in.npz", "out.json", "w.py"))
        worker.write_text(PEPE_WORKER)
        np.savez(inp, crops=np.array(crops, dtype=object), radius=radii, frac=fracs,
                 beta=np.array(betas, dtype=object), guess=np.array(guesses, dtype=object),
                 fs=FS, s=S)
        subprocess.run([PEPE_PY, str(worker), str(inp), str(outp),
                        json.dumps(variants or PEPE_VARIANTS)], check=True, env=env)
        return json.loads(outp.read_text())


def compare_pepe(args) -> dict:
    """pepe-granular and granlab on the same disks (exact integer radius) with the same G^2
    initial guesses, noise-free and noisy, both timed in CPU seconds of a single-threaded
    process; pepe at each of PEPE_VARIANTS, the ratio at its most accurate one."""
    out = {"version": "pepe-granular 1.2.9", "clock": "process CPU time, one thread each"}
    for label, kw, blur in (("noise_free", {}, 0.0), ("noisy", NOISY, 0.8)):
        disks = integer_radius_disks(args.n_pepe, 1, **kw)
        g = run_granlab(disks, blur_px=blur)
        guesses = [np.asarray(x) for x in g["g2_f"]]
        try:
            pepe = run_pepe(disks, guesses)
        except (OSError, subprocess.CalledProcessError) as exc:
            return {"error": str(exc)}
        g_ms = 1e3 * g["t_total"] / len(disks)
        gfe, gae = errors(disks, g["f"], g["a"])
        rows = []
        for name, r in pepe.items():
            fe, ae = errors(disks, r["f"], r["a"])
            rows.append({"settings": name, "ms_per_disk": 1e3 * float(np.mean(r["cpu_s"])),
                         "force_err_median": fe, "alpha_err_median": ae})
        best = min(rows, key=lambda r: r["force_err_median"])
        out[label] = {"n_disks": len(disks), "granlab_ms_per_disk": g_ms,
                      "granlab_force_err_median": gfe, "granlab_alpha_err_median": gae,
                      "pepe": rows, "pepe_best": best["settings"],
                      "speed_ratio": best["ms_per_disk"] / g_ms}
        print("pepe", label, json.dumps(out[label]), flush=True)
    return out


def z4_timing(n, seeds) -> dict:
    """Pooled ms/disk and converged fraction of the 4-contact disks among 3n per seed,
    noise-free and noisy; per seed too."""
    out = {}
    for label, kw, blur in (("z4", {}, 0.0), ("z4_noisy", NOISY, 0.8)):
        t_all, n_all, conv, per = 0.0, 0, [], {}
        for seed in [7] + [s for s in seeds if s != 7]:
            d4 = [d for d in synthetic_disks(3 * n, seed=seed, pixel_size_m=S,
                                             f_sigma_n_per_m=FS, **kw) if len(d["beta"]) == 4]
            g = run_granlab(d4, blur_px=blur)
            t_all += g["t_total"]
            n_all += len(d4)
            conv += list(g["residual"] <= MAX_RESIDUAL)
            per[str(seed)] = 1e3 * g["t_total"] / len(d4)
        out[f"{label}_ms_per_disk"] = 1e3 * t_all / n_all
        out[f"{label}_n_disks"] = n_all
        out[f"{label}_ms_per_disk_per_seed"] = per
        out[f"{label}_converged_fraction"] = float(np.mean(conv))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--n-pepe", type=int, default=8)
    ap.add_argument("--seeds", default="1,11,3,5,7")
    ap.add_argument("--json", default=None)
    ap.add_argument("--pepe-only", action="store_true", help="only the pepe comparison")
    ap.add_argument("--no-pepe", action="store_true", help="without the pepe comparison "
                    "(--pepe-only writes it to results/bench_forces_pepe.json)")
    ap.add_argument("--settings", default="{}", help="SolverSettings overrides, JSON")
    args = ap.parse_args(argv)
    EXTRA.update(json.loads(args.settings))
    res = {}
    _warm()
    if args.pepe_only:
        res["pepe"] = compare_pepe(args)
        print(json.dumps(res, indent=2))
        if "error" in res["pepe"]:  # keep the last good results; say why
            sys.exit("pepe-granular did not run (install: pip install pepe-granular==1.2.9 "
                     f"lmfit); results/bench_forces_pepe.json left as it was: "
                     f"{res['pepe']['error']}")
        write_result(res, argv, "bench_forces_pepe")
        return res
    seeds = [int(v) for v in args.seeds.split(",")]
    for label, kw, blur in (("noise_free", {}, 0.0), ("noisy", NOISY, 0.8)):
        disks = synthetic_disks(args.n, seed=1, pixel_size_m=S, f_sigma_n_per_m=FS, **kw)
        g = run_granlab(disks, blur_px=blur)
        fe, ae = errors(disks, g["f"], g["a"])
        gfe, _ = errors(disks, g["g2_f"], [np.zeros_like(d["alpha"]) for d in disks])
        res[label] = {"n_disks": args.n, "force_err_median": fe, "alpha_err_median": ae,
                      **convergence(disks, g),
                      "exact_fraction": float(np.mean(g["residual"] <= 0.05)),
                      "ms_per_disk": 1e3 * g["t_total"] / args.n,
                      "gsquared_force_err_median": gfe,
                      "gsquared_ms_per_disk": 1e3 * g["t_g2"] / args.n,
                      "seeds": per_seed(args.n, seeds, kw, blur)}
        if label == "noisy":  # the same disks without the blur in the model
            g0 = run_granlab(disks)
            res[label]["blur_not_modelled"] = {
                "force_err_median": errors(disks, g0["f"], g0["a"])[0], **convergence(disks, g0),
                "ms_per_disk": 1e3 * g0["t_total"] / args.n}
        print(label, json.dumps(res[label]), flush=True)
    # z = 4 timing: every 4-contact disk of 3n disks per seed, pooled over the seeds (one
    # seed's 3n disks hold only ~15-20: too few for a mean over a long-tailed distribution)
    res.update(z4_timing(args.n, seeds))
    res["frame_1700_s_estimate"] = res["z4_ms_per_disk"] * 1.7
    # the process-pool speed-up: benchmarks/bench_forces_parallel.py (enough work to
    # amortise the pool's start-up)
    if not args.no_pepe:
        res["pepe"] = compare_pepe(args)
    res["restarts"] = EXTRA.get("n_restarts", RESTARTS)
    res["settings_overrides"] = EXTRA
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    write_result(res, argv)
    return res


def write_result(res: dict, argv, name: str = "bench_forces") -> None:
    """benchmarks/results/<name>.json (the results-page format)."""
    import platform

    rows = [[label, res[label]["n_disks"], round(res[label]["ms_per_disk"], 2),
             round(res[label]["force_err_median"], 4), round(res[label]["alpha_err_median"], 4),
             round(res[label]["converged_fraction"], 3),
             round(res[label]["converged_but_wrong_fraction"], 3)]
            for label in ("noise_free", "noisy") if label in res]
    rows += [[f"{lab} z = 4 (pooled seeds)", res[f"{lab}_n_disks"],
              round(res[f"{lab}_ms_per_disk"], 2), "", "",
              round(res[f"{lab}_converged_fraction"], 3), ""] for lab in ("z4", "z4_noisy")
             if f"{lab}_n_disks" in res]
    tables = [] if not rows else [{"title": "Isolated kernel-rendered disks (granlab photoelastic)",
               "columns": ["disks", "n", "CPU ms/disk", "median force error",
                           "median |dalpha| rad", "converged", "converged but wrong"],
               "rows": rows, "notes": "50 px/d, 2-6 contacts, |alpha| <= 0.4 rad; noisy: "
               "blur 0.8 px (modelled) + noise 0.015. CPU time of one single-threaded "
               "process. The cost per disk on realistic frames is in bench_forces_warm."}]
    warm = Path(__file__).resolve().parent / "results" / "bench_forces_warm.json"
    if tables and warm.is_file():  # the realistic-frame cost beside the headline
        w = json.loads(warm.read_text())
        real = w["tables"][2]["rows"][0]
        tables[0]["rows"].append([f"realistic DEM twin frames ({w['date']}, "
                                  "bench_forces_warm, cold)", f"{real[0]} frames", real[1],
                                  "", "", "", ""])
        tables[0]["notes"] += (" Realistic frames: CPU ms per disk over every disk of "
                               f"{real[0]} frames of 404 disks (min {real[2]}, max {real[3]}).")
    targets = []
    pepe = res.get("pepe", {})
    for label in ("noise_free", "noisy"):
        if label not in pepe:
            continue
        p = pepe[label]
        prow = [[f"pepe: {r['settings']}", round(r["ms_per_disk"], 1),
                 round(r["force_err_median"], 4), round(r["alpha_err_median"], 4)]
                for r in p["pepe"]]
        prow.append(["granlab photoelastic", round(p["granlab_ms_per_disk"], 2),
                     round(p["granlab_force_err_median"], 4),
                     round(p["granlab_alpha_err_median"], 4)])
        tables.append({"title": f"pepe-granular 1.2.9 vs granlab, {label.replace('_', '-')} "
                                f"({p['n_disks']} disks, exact integer radius)",
                       "columns": ["solver", "CPU ms/disk", "median force error",
                                   "median |dalpha| rad"],
                       "rows": prow, "notes": f"same disks and G^2 starts; one clock (process "
                       f"CPU, one thread each). Ratio at pepe's most accurate settings "
                       f"({p['pepe_best']}): {p['speed_ratio']:.0f}x"})
        targets.append({"what": f"speed vs pepe at its most accurate settings, {label}",
                        "target": ">= 50x", "measured": f"{p['speed_ratio']:.0f}x",
                        "met": bool(p["speed_ratio"] >= 50)})
    out = {"benchmark": name, "title": "Photoelastic force solver on isolated disks"
           if name == "bench_forces" else "pepe-granular vs granlab on isolated disks",
           "command": "python benchmarks/bench_forces.py " + " ".join(argv or sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d", time.gmtime()),
           "machine": f"{os.cpu_count()}-core {platform.machine()} shared build VM, "
                      f"{platform.system()}, Python {platform.python_version()}",
           "data": "twin kernel renders (granlab-generated); the peer is pepe-granular",
           "tables": tables, "targets": targets}
    path = Path(__file__).resolve().parent / "results" / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
