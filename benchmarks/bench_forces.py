"""Benchmark of the photoelastic force solver (issue 5).

Kernel-rendered disks at 50 px per diameter, 2–6 contacts, |alpha| <= 0.4 rad, forces
in balance; noise-free and with the twin's default optics (blur 0.8 px, noise 0.015;
the solver models the blur, ``blur_px`` 0.8, unless stated). Measures granlab's
`photoelastic` solver (one core; times are CPU seconds of this process), the `gsquared`
estimate, and pepe-granular on the same disks in the same run (pepe lives in its own
virtual environment, default /work/venv-pepe, pinned pepe-granular==1.2.9).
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
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from granlab.plugins.forces import PhotoelasticSolver
from granlab.plugins.forces.gsq import g2_initial_guess
from granlab.plugins.forces.solver import SolverSettings, pack_batch, solve_batch
from granlab.plugins.forces.synthetic import synthetic_disks

S, FS = 2e-4, 250.0
PEPE_PY = os.environ.get("PEPE_PYTHON", "/work/venv-pepe/bin/python")

PEPE_WORKER = r'''
import sys, time, numpy as np
from pepe.analysis import forceOptimize
d = np.load(sys.argv[1], allow_pickle=True)
out_f, out_a, times = [], [], []
for i in [0] + list(range(len(d["crops"]))):  # the first call compiles pepe's numba code
    img = d["crops"][i]; r = float(d["radius"][i]); fx, fy = d["frac"][i]
    h = (img.shape[0] - 1) / 2
    beta_p = d["beta"][i] + np.pi / 2          # granlab beta -> pepe beta
    f0 = d["guess"][i]
    t = time.perf_counter()
    f, b, a, res = forceOptimize(f0, beta_p, np.zeros_like(f0), r, np.array([h + fy, h + fx]),
                                 img, float(d["fs"]), 1.0 / float(d["s"]), False,
                                 parametersToFit=["f", "a"], allowAddForces=False,
                                 allowRemoveForces=False)
    times.append(time.perf_counter() - t)
    if len(times) == 1:
        continue
    out_f.append(np.asarray(f, float)); out_a.append(-np.asarray(a, float))
np.savez(sys.argv[2], f=np.array(out_f, dtype=object), a=np.array(out_a, dtype=object),
         t=np.array(times[1:]))
'''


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
    """Compile (load the numba cache) and build the G^2 curves of every radius used."""
    from granlab.plugins.forces.gsq import model_g2_curve

    for r in range(22, 29):
        model_g2_curve(r, "dark", 0.1)
    run_granlab(synthetic_disks(2, seed=99, pixel_size_m=S, f_sigma_n_per_m=FS))


def _solve_chunk(seed_n):
    seed, n = seed_n
    disks = synthetic_disks(n, seed=seed, pixel_size_m=S, f_sigma_n_per_m=FS)
    t = time.perf_counter()
    run_granlab(disks)
    return time.perf_counter() - t  # wall time: compared across processes


def run_pepe(disks, guesses):
    crops, radii, fracs, betas = _arrays(disks)
    with tempfile.TemporaryDirectory() as tmp:
        inp, outp, worker = (Path(tmp) / n for n in ("in.npz", "out.npz", "w.py"))
        worker.write_text(PEPE_WORKER)
        np.savez(inp, crops=np.array(crops, dtype=object), radius=radii, frac=fracs,
                 beta=np.array(betas, dtype=object), guess=np.array(guesses, dtype=object),
                 fs=FS, s=S)
        subprocess.run([PEPE_PY, str(worker), str(inp), str(outp)], check=True)
        r = np.load(outp, allow_pickle=True)
        return list(r["f"]), list(r["a"]), r["t"]


def compare_pepe(args) -> dict:
    """pepe-granular and granlab on the same disks with the same G^2 initial guesses."""
    disks = synthetic_disks(args.n, seed=1, pixel_size_m=S, f_sigma_n_per_m=FS)[: args.n_pepe]
    g = run_granlab(disks)
    guesses = [np.asarray(x) for x in g["g2_f"]]
    try:
        pf, pa, pt = run_pepe(disks, guesses)
    except (OSError, subprocess.CalledProcessError) as exc:
        return {"error": str(exc)}
    pfe, pae = errors(disks, pf, pa)
    gfe, gae = errors(disks, g["f"], g["a"])
    return {"version": "pepe-granular 1.2.9", "n_disks": len(disks),
            "pepe_s_per_disk": float(np.mean(pt)),
            "granlab_s_per_disk": g["t_total"] / len(disks),
            "speed_ratio": float(np.mean(pt)) / (g["t_total"] / len(disks)),
            "pepe_force_err_median": pfe, "pepe_alpha_err_median": pae,
            "granlab_force_err_median": gfe, "granlab_alpha_err_median": gae}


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
    ap.add_argument("--settings", default="{}", help="SolverSettings overrides, JSON")
    args = ap.parse_args(argv)
    EXTRA.update(json.loads(args.settings))
    res = {}
    _warm()
    if args.pepe_only:
        res["pepe"] = compare_pepe(args)
        print(json.dumps(res, indent=2))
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
    # two processes on two cores vs one, both timed over the same work (rendering the
    # chunk's disks + solving them): _solve_chunk's own return is the solve alone
    n2 = max(args.n // 2, 8)
    t = time.perf_counter()
    for s in (21, 22):
        _solve_chunk((s, n2))
    t_one = time.perf_counter() - t
    with ProcessPoolExecutor(2, initializer=_warm) as ex:
        list(ex.map(_solve_chunk, [(99, 1), (98, 1)]))  # wait for both workers
        t = time.perf_counter()
        list(ex.map(_solve_chunk, [(21, n2), (22, n2)]))
        t_two = time.perf_counter() - t
    res["speedup_2_processes"] = t_one / t_two
    res["pepe"] = compare_pepe(args)
    res["restarts"] = EXTRA.get("n_restarts", RESTARTS)
    res["settings_overrides"] = EXTRA
    s_disk = res["z4_ms_per_disk"] / 1e3
    res["paper_scale"] = {"cpu_hours": s_disk * 1700 * 2000 / 3600,
                          "dask_wall_hours": {str(n): s_disk * 1700 * 2000 / 3600 / n
                                              for n in (16, 64, 256)}}
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
