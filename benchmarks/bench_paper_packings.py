"""Two independent packings of the six walls of the paper set: what holds across them.

Twin-only. Reads two data folders of ``bench_paper_six.py`` (each analysed by it: its
``six_summary.json`` and its pipeline run ``six_run``), one per packing seed, e.g.

    python benchmarks/bench_paper_six.py --data DIR0                 # seed 0
    python benchmarks/bench_paper_six.py --seed 1 --data DIR1        # seed 1
    python benchmarks/bench_paper_packings.py --data DIR0 DIR1 --seeds 0 1

Per wall: v_slip/V and MAE of each packing with their block errors, and their
difference in combined errors √(SEM₀² + SEM₁²); the two packings of each wall combined
with ``granlab combine`` (Python ``granlab.combine_runs``, equal weights: the mean, its
error from the two runs' scatter with 1 degree of freedom, the within-run error and the
between-packing sd). Per packing: the slip order, the leave-one-wall-out count, ρ(MAE,
v_slip), the slip step's first-ranked observable and ``disk-g2-tracks``' ρ, and the
one-parameter-set nonlocal fit (χ²_red, b). Between packings: Spearman ρ of the six
walls' v_slip and of their MAE (n = 6, exact permutation p).

The tables go into ``benchmarks/results/paper_six.json`` after its own (titles marked
"— packings"); the combined tables of each wall go to ``OUT/<wall>`` (``--out``, default
``DIR1/combined``), with ``OUT/packings_summary.json``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import table  # noqa: E402
from bench_paper_six import (  # noqa: E402
    LABEL,
    PACKING_MARK,
    RESULT_PATH,
    SLIP_FACTOR,
    _f,
    add_tables,
    comparison,
    v_wall,
)

from granlab.core.engine.results import Run  # noqa: E402

TAG = PACKING_MARK + "s {a} and {b}"


def spearman_exact(x: list[float], y: list[float]) -> tuple[float, float]:
    """Spearman ρ of two samples (no ties) and its two-sided exact permutation p-value
    (all n! orderings; n ≤ 8)."""
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    n = len(x)
    if n > 8:
        raise ValueError(f"exact permutation test for n ≤ 8, got n = {n}")

    def rho(r: np.ndarray) -> float:
        return 1.0 - 6.0 * float(np.sum((rx - r) ** 2)) / (n * (n * n - 1))

    obs = rho(ry)
    perms = [rho(np.array(p)) for p in itertools.permutations(range(n))]
    p = float(np.mean([abs(v) >= abs(obs) - 1e-12 for v in perms]))
    return obs, p


def z_diff(a: float, sa: float, b: float, sb: float) -> float:
    """(b − a) in combined errors √(sa² + sb²)."""
    return (b - a) / float(np.hypot(sa, sb))


def combined(dirs: list[Path], wall: str, out: Path) -> dict:
    """The two packings of ``wall`` through ``granlab.combine_runs`` (equal weights)."""
    import granlab

    res = granlab.combine_runs([d / "six_run" for d in dirs], [wall], out / wall)
    return res["scalars"]


def wall_table(sums: list[dict], dirs: list[Path], seeds: list[int], out: Path) -> tuple:
    rows, comb_rows, rec = [], [], {}
    s0, s1 = seeds
    for w in sums[0]["walls"]:
        a, b = sums[0]["walls"][w], sums[1]["walls"][w]
        zv = z_diff(a["v_slip"], a["v_slip_sem"], b["v_slip"], b["v_slip_sem"])
        zm = z_diff(a["mae"], a["mae_sem"], b["mae"], b["mae_sem"])
        rows.append([LABEL[w], _f(a["v_slip"], 5), _f(a["v_slip_sem"], 5),
                     _f(b["v_slip"], 5), _f(b["v_slip_sem"], 5), _f(zv, 2),
                     _f(a["mae"], 3), _f(a["mae_sem"], 3),
                     _f(b["mae"], 3), _f(b["mae_sem"], 3), _f(zm, 2),
                     _f(b["ratio"], 2), "yes" if b["within"] else "no"])
        sc = combined(dirs, w, out)
        vw = v_wall(dirs[0], w)
        v, m = sc["v_slip_m_s"], sc["mae"]
        comb_rows.append([LABEL[w], _f(v["value"] / vw, 5), _f(v["sem"] / vw, 5),
                          _f(v["sem_within"] / vw, 5), _f(v["between_sd"] / vw, 5),
                          _f(m["value"], 3), _f(m["sem"], 3), _f(m["sem_within"], 3),
                          _f(m["between_sd"], 3)])
        rec[w] = {"z_v_slip": zv, "z_mae": zm, "combined": sc, "v_wall_m_s": vw}
    cols = ["wall", f"v_slip/V s{s0}", "±", f"v_slip/V s{s1}", "±", "Δ/σ", f"MAE s{s0}",
            "±", f"MAE s{s1}", "±", "Δ/σ", f"LOO ratio s{s1}", f"≤{SLIP_FACTOR}× s{s1}"]
    ccols = ["wall", "v_slip/V", "±", "± within", "between sd", "MAE", "±", "± within",
             "between sd"]
    return rows, cols, comb_rows, ccols, rec


def nonlocal_b(s: dict) -> str:
    fit = s["models"].get("nonlocal-kk", {})
    b = (fit.get("params") or {}).get("b", {})
    ci = (f" [{b['ci_low']:.3g}, {b['ci_high']:.3g}]"
          if b.get("ci_low") is not None and b.get("ci_high") is not None else "")
    at = "; at a bound: " + ", ".join(fit["at_bound"]) if fit.get("at_bound") else ""
    return f"{b.get('value', float('nan')):.3g}{ci}{at}"


def packing_rows(sums: list[dict], seeds: list[int], dirs: list[Path]) -> list:
    rows = []
    for seed, s, d in zip(seeds, sums, dirs, strict=True):
        comp = s.get("comparison") or comparison_of(d)
        first = comp["ranking"][0]["observable"] if comp["ranking"] else "none"
        g2 = comp["spearman"].get("disk-g2-tracks", {})
        rank_g2 = next((r["rank"] for r in comp["ranking"]
                        if r["observable"] == "disk-g2-tracks"), None)
        sp = s["summary"].get("spearman_mae_v_slip") or {}
        n_in = sum(w["within"] for w in s["walls"].values())
        chi = (s["models"].get("nonlocal-kk") or {}).get("chi2_red")
        rows.append([seed, " < ".join(LABEL[w] for w in s["order"]),
                     f"{n_in} of {len(s['walls'])}",
                     f"{_f(sp.get('rho'), 2)} {sp.get('ci')}", first,
                     f"{_f(g2.get('rho'), 2)} {g2.get('ci')} (rank {rank_g2})",
                     _f(chi, 2), nonlocal_b(s)])
    return rows


def pooled_config(dirs: list[Path], seeds: list[int]) -> dict:
    """One config with the experiments of both packings (``<wall>-s<seed>``; their
    ``geometry.outer_wall`` groups the two packings of a wall) and the same models."""
    cfgs = [yaml.safe_load((d / "six_config.yaml").read_text()) for d in dirs]
    exps = [{"name": f"{e['name']}-s{seed}", "path": e["path"]}
            for seed, c in zip(seeds, cfgs, strict=True) for e in c["experiments"]]
    return {"experiments": exps, "models": cfgs[0]["models"]}


def pooled_loo(dirs: list[Path], seeds: list[int], out: Path) -> tuple[list, list, str]:
    """The twelve experiments in one analysis (``OUT/pooled_run``), leave-one-wall-out
    with both packings of the left-out wall left out together (the slip step's default
    ``leave_out: wall``). Per wall: each packing's v_slip/V and LOO v_slip/V, and the
    two packings' mean measured against their mean prediction."""
    import granlab

    run = granlab.analyze(pooled_config(dirs, seeds), out / "pooled_run", until="slip")
    per = {r["experiment"]: r for r in run.slip.get("walls", [])}
    rows, n_exp, n_wall = [], 0, 0
    for w in json.loads((dirs[0] / "six_summary.json").read_text())["walls"]:
        vw = v_wall(dirs[0], w)
        recs = [per.get(f"{w}-s{seed}", {}) for seed in seeds]
        meas = [r.get("v_slip", np.nan) / vw for r in recs]
        loo = [(r.get("v_slip_loo") or np.nan) / vw for r in recs]
        fac = [r.get("slip_factor") or np.inf for r in recs]
        n_exp += sum(f <= SLIP_FACTOR for f in fac)
        ratio = float(np.mean(loo) / np.mean(meas))
        ok = bool(np.isfinite(ratio) and ratio > 0 and max(ratio, 1 / ratio) <= SLIP_FACTOR)
        n_wall += ok
        rows.append([LABEL[w], *(_f(x, 5) for x in (*meas, *loo)), _f(ratio, 2),
                     "yes" if ok else "no"])
    s = run.slip.get("summary", {})
    sp = s.get("spearman_mae_v_slip") or {}
    ci = "[" + ", ".join(str(_f(c, 2)) for c in sp.get("ci") or []) + "]"
    fit = (run.models.get("nonlocal-kk") or {}).get("fit") or {}
    b = (fit.get("params") or {}).get("b") or {}
    note = (f"One analysis of the {2 * len(rows)} runs; LOO leaves out both packings of "
            f"a wall. Within {SLIP_FACTOR}×: {n_exp} of {2 * len(rows)} runs, {n_wall} of "
            f"{len(rows)} walls (mean of the two predictions against the mean of the two "
            f"measured slips). ρ(MAE, v_slip) over the runs {_f(sp.get('rho'), 2)} "
            f"{ci}; nonlocal-kk on all runs χ²_red {_f(fit.get('chi2_red'), 2)}, "
            f"b {_f(b.get('value'), 3)} [{_f(b.get('ci_low'), 3)}, {_f(b.get('ci_high'), 3)}].")
    return rows, [n_exp, n_wall, len(rows)], note


def comparison_of(data: Path) -> dict:
    """The slip step's comparison from a run analysed before ``six_summary.json`` kept it."""
    return comparison(Run(data / "six_run"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", nargs=2, required=True, help="the two data folders")
    ap.add_argument("--seeds", nargs=2, type=int, default=[0, 1])
    ap.add_argument("--out", help="folder for the combined runs (default DIR1/combined)")
    ap.add_argument("--pooled", action="store_true",
                    help="also analyse the twelve runs together, leave-one-wall-out with "
                    "both packings of a wall left out (OUT/pooled_run)")
    a = ap.parse_args()
    dirs = [Path(d).resolve() for d in a.data]
    out_dir = Path(a.out).resolve() if a.out else dirs[1] / "combined"
    sums = [json.loads((d / "six_summary.json").read_text()) for d in dirs]
    rows, cols, crows, ccols, rec = wall_table(sums, dirs, a.seeds, out_dir)
    walls = list(sums[0]["walls"])
    sv = spearman_exact([sums[0]["walls"][w]["v_slip"] for w in walls],
                        [sums[1]["walls"][w]["v_slip"] for w in walls])
    sm = spearman_exact([sums[0]["walls"][w]["mae"] for w in walls],
                        [sums[1]["walls"][w]["mae"] for w in walls])
    tag = TAG.format(a=a.seeds[0], b=a.seeds[1])
    cmd = ("python benchmarks/bench_paper_packings.py --data DIR0 DIR1 --seeds "
           f"{a.seeds[0]} {a.seeds[1]}")
    n_v = sum(abs(r["z_v_slip"]) <= 2 for r in rec.values())
    n_m = sum(abs(r["z_mae"]) <= 2 for r in rec.values())
    tabs = [
        table("Two packings per wall: slip and MAE" + tag, cols, rows,
              f"Block errors of each run; Δ/σ = (seed {a.seeds[1]} − seed {a.seeds[0]}) "
              f"/ √(SEM₀² + SEM₁²). Within 2σ: v_slip {n_v} of 6, MAE {n_m} of 6. "
              f"Between packings (n = 6, weak): Spearman of v_slip {sv[0]:.2f} "
              f"(exact p {sv[1]:.3f}), of MAE {sm[0]:.2f} (p {sm[1]:.3f}).",
              command=cmd),
        table("Two packings per wall combined (granlab combine)" + tag, ccols, crows,
              "Equal weights: mean of the two runs, ± = their scatter sd/√2 (1 degree of "
              "freedom: a 95 % interval is ± 12.7 of it), ± within = the mean's error from "
              "the runs' own errors alone, between sd = √max(0, sd² − mean SEM²) (τ, per "
              "packing).", command=cmd),
        table("Each packing's six-wall analysis" + tag,
              ["seed", "slip order", f"LOO ≤{SLIP_FACTOR}×", "ρ(MAE, v_slip) [95 %]",
               "first observable", "ρ(disk-g2-tracks, v_slip) [95 %]",
               "nonlocal-kk χ²_red", "b [95 %]"],
              packing_rows(sums, a.seeds, dirs),
              "One parameter set per model for the six walls of one packing.",
              command=cmd)]
    if a.pooled:
        prow, counts, pnote = pooled_loo(dirs, a.seeds, out_dir)
        s0, s1 = a.seeds
        tabs.append(table(
            "Leave-one-wall-out on both packings together" + tag,
            ["wall", f"v_slip/V s{s0}", f"v_slip/V s{s1}", f"LOO s{s0}", f"LOO s{s1}",
             "LOO mean / measured mean", f"≤{SLIP_FACTOR}×"], prow, pnote, command=cmd
            + " --pooled"))
    add_tables(RESULT_PATH, tabs, tag)
    out = {"walls": rec, "spearman_v_slip": sv, "spearman_mae": sm}
    (out_dir / "packings_summary.json").write_text(json.dumps(out, indent=1, default=str))
    for t in tabs:
        print(t["title"])
        for r in t["rows"]:
            print("  ", r)
        print("  ", t["notes"])


if __name__ == "__main__":
    main()
