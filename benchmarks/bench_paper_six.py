"""The six walls of the paper set at the paper's drive, through the whole pipeline.

Twin-only. One DEM run per wall (S.I., S.O., L.I., L.O., leafspring, smooth) of the paper
set (``granlab.plugins.twin.paperset.PAPER_DEM``), generated exactly as
``bench_paper_rate.py`` does at 1.1 cm/s: seed ``--seed``, ``--settle-d`` d of settling,
``--frames`` frames ``--step-d`` d apart, frames rendered at 20 px/d, fringe constant
300 N/m. A run folder ``DATA/<wall>_v11.00mm`` that holds a finished run (its
``rate_run.json``) is reused, so the runs of ``bench_paper_rate.py --data DATA`` count.

The six go through one multi-experiment ``granlab.analyze(..., until="slip")``, as a
user's config would (the demo's model list; every step at its defaults): trajectories =
the truth particle table, contacts = truth forces with reported Gaussian errors
(``bench_twin_sem.noisy_contacts``), the rendered frames for the fluctuation stage.
So: stress, the rheology fit (one parameter set for the six walls, χ²_red with the
pipeline's block errors), the θ collapse of ``kim-kamrin``, and the slip step with its
leave-one-wall-out prediction (refit without the left-out wall). The run folder
``DATA/six_run`` is the pipeline's own: a second call reuses every cached step.

Writes ``benchmarks/results/paper_six.json``. ``--drive M_S`` simulates the inner wall at
another speed (frames still recorded in the paper's time, run folders ``<wall>_v<mm/s>``)
and adds its tables, marked with the drive, beside the others
(``bench_paper_slow.py`` compares the two drives); ``--basal-mu MU`` runs the walls with
another basal friction coefficient (the paper set's is 0.2; give the runs their own
``--data`` folder) and adds its tables, marked with it, in the same way.

    python benchmarks/bench_paper_six.py --data DATA
    granlab analyze DATA/six_config.yaml --out DATA/six_run --until slip  # the same run
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import RESULTS_DIR, dumps, machine, table, target, today, validate, write_result  # noqa: E402
from bench_paper_rate import generate, run_arguments, run_dir  # noqa: E402
from bench_twin_sem import noisy_contacts, truth_experiment  # noqa: E402

WALLS = ("SI", "SO", "LI", "LO", "leafspring", "smooth")
LABEL = {"SI": "S.I.", "SO": "S.O.", "LI": "L.I.", "LO": "L.O.", "leafspring": "leafspring",
         "smooth": "smooth"}
DRIVE_M_S = 0.011
#: the demo's models (granlab.plugins.twin.demo.write_configs)
MODELS = ["nonlocal-kk", "local", "kim-kamrin", "bouzid"]
SLIP_FACTOR = 1.5
#: issue 8's target: this many of the six walls within SLIP_FACTOR
LOO_NEEDED = 4
#: kim-kamrin's collapse measure in its fit's ``extra``
COLLAPSE_KEYS = ("n_points", "p", "rms_before", "rms_after", "between_walls_before",
                 "between_walls_after")


RESULT_PATH = RESULTS_DIR / "paper_six.json"
#: in paper_six.json the titles of the tables of other packings (and of their
#: comparison, bench_paper_packings.py) carry this mark; a seed-0 rewrite keeps them
PACKING_MARK = " — packing"
SEED_TAG = PACKING_MARK + " seed {seed}"
#: the generator settings of bench_paper_rate.py; the command line names only changes
DEFAULTS = {"seed": 0, "frames": 120, "step_d": 0.1, "settle_d": 4.0, "drive": DRIVE_M_S,
            "basal_mu": None}
#: the tables of a run at another drive carry this mark
DRIVE_TAG = " — drive {cm_s:.2g} cm/s"
#: the tables of a run with another basal friction carry this mark
BASAL_TAG = " — basal friction {mu:g}"


def cpu_s() -> float:
    """CPU seconds of this process and its finished children."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def experiment_file(run: Path, a: argparse.Namespace) -> Path:
    """The run's truth-table experiment (``experiment_bench.yaml``), written once: the
    same contacts (error draw seed + 7) as ``bench_paper_rate.py``."""
    path = run / "experiment_bench.yaml"
    contacts = run / "bench_forces" / "truth" / "contacts.parquet"
    if not contacts.is_file():
        noisy_contacts(run, a.force_rel, a.force_floor, a.seed + 7)
    if not path.is_file():
        truth_experiment(run, contacts)
    return path


def pipeline_config(data: Path, walls: list[str], a: argparse.Namespace) -> dict:
    exps = [{"name": w, "path": str(experiment_file(run_dir(data, w, a.drive), a))}
            for w in walls]
    return {"experiments": exps, "models": list(MODELS)}


def analyse(data: Path, walls: list[str], a: argparse.Namespace):
    """The six-wall analysis (cached by granlab in ``DATA/six_run``); its CPU and wall
    seconds are kept in ``DATA/six_run_cost.json`` from the call that ran every step."""
    import granlab

    out = data / "six_run"
    cfg = pipeline_config(data, walls, a)
    (data / "six_config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    c0, t0 = cpu_s(), time.time()
    run = granlab.analyze(cfg, out, until="slip")
    cost_path = data / "six_run_cost.json"
    steps = run.manifest.get("steps", {})
    ran = [k for k, v in steps.items() if v.get("status") == "done"]
    # the cost of the whole analysis: a call that re-ran only some steps (e.g. the slip
    # step after its options changed) leaves the recorded cost alone
    cached = [k for k, v in steps.items() if v.get("status") == "cached"]
    if not cost_path.exists() or (ran and not cached):
        cost = {"cpu_s": cpu_s() - c0, "wall_s": time.time() - t0, "steps_run": ran,
                "step_wall_s": {k: v.get("seconds") for k, v in steps.items()}}
        cost_path.write_text(json.dumps(cost, indent=1))
    return run, json.loads(cost_path.read_text())


def _f(x, nd: int = 4):
    return None if x is None or not np.isfinite(float(x)) else round(float(x), nd)


def truth_figures(data: Path, wall: str, drive: float = DRIVE_M_S) -> dict:
    """The twin's truth figures of the run of ``wall`` at ``drive`` (m/s) in ``data``
    (truth/truth.json)."""
    path = run_dir(data, wall, drive) / "truth" / "truth.json"
    return json.loads(path.read_text())["figures"]


def v_wall(data: Path, wall: str, figures: dict | None = None) -> float:
    """The inner wall's speed (m/s) of the run of ``wall``, from its truth figures."""
    truth = figures if figures is not None else truth_figures(data, wall)
    return truth["v_slip_m_s"] / truth["v_slip_over_v_wall"]


def wall_rows(run, data: Path, walls: list[str], drive: float = DRIVE_M_S
              ) -> tuple[list, dict]:
    """Per wall: slip, its LOO prediction, MAE, P and I at the inner wall, CPU. The
    pipeline's I is in the recorded time of the paper's drive; it is scaled by
    ``drive`` / the paper's drive to the simulated flow's (the truth's I is that already)."""
    per = {r["experiment"]: r for r in run.slip.get("walls", [])}
    rows, rec = [], {}
    for w in walls:
        d = run_dir(data, w, drive)
        truth = truth_figures(data, w, drive)
        vw = v_wall(data, w, truth)
        res = run.results(w)
        kin, fl = res.get("kinematics", {}), res.get("fluctuations", {})
        st = run.table(w, "stress_profile").sort_values("r")
        meas = run.table(w, "rheology_measured").sort_values("r")
        s = per.get(w, {})
        r = {"v_slip": kin["v_slip_m_s"] / vw, "v_slip_sem": kin["v_slip_sem_m_s"] / vw,
             "v_slip_loo": (s.get("v_slip_loo") or np.nan) / vw,
             "factor": s.get("slip_factor"), "mae": fl.get("mae"), "mae_sem": fl.get("mae_sem"),
             "p_inner": float(st["pressure"].iloc[0]),
             "i_inner": float(meas["I"].iloc[0]) * drive / DRIVE_M_S,
             "i_inner_truth": truth.get("inertial_number_inner_measured"),
             "p_outer_truth": truth.get("outer_pressure_n_per_m"),
             "rmse_ratio": s.get("rmse_ratio"),
             "gen_cpu_s": json.loads((d / "rate_run.json").read_text())["cpu_s"]}
        r["ratio"] = r["v_slip_loo"] / r["v_slip"]
        r["within"] = bool(r["factor"] is not None and r["factor"] <= SLIP_FACTOR)
        rec[w] = r
        rows.append([LABEL[w], _f(r["v_slip"]), _f(r["v_slip_sem"]), _f(r["v_slip_loo"]),
                     _f(r["ratio"], 2), "yes" if r["within"] else "no", _f(r["mae"], 3),
                     _f(r["mae_sem"], 3), _f(r["p_inner"], 2), _f(r["i_inner"], 5),
                     _f(r["i_inner_truth"], 5), round(r["gen_cpu_s"])])
    return rows, rec


def bounds(name: str) -> dict[str, tuple[float, float]]:
    import granlab

    model = granlab.default_registry().create("rheology_model", name)
    return {p.name: (p.lower, p.upper) for p in model.parameters}


def model_rows(run) -> tuple[list, dict]:
    """Per model: χ²_red, each parameter with its interval and whether it sits at a bound;
    kim-kamrin's collapse measure."""
    rows, rec = [], {}
    for name, m in run.models.items():
        fit, lim = m["fit"], bounds(name)
        parts, at = [], []
        for p, v in fit["params"].items():
            lo, hi = lim.get(p, (-np.inf, np.inf))
            val = v["value"]
            if val is not None and (val <= lo * (1 + 1e-3) or val >= hi * (1 - 1e-3)):
                at.append(f"{p} (value)")
            elif not v.get("fixed") and any(v.get("ci_at_bound") or []):
                at.append(f"{p} (interval)")
            ci = (f" [{v['ci_low']:.3g}, {v['ci_high']:.3g}]"
                  if v.get("ci_low") is not None and v.get("ci_high") is not None else "")
            parts.append(f"{p} {val:.3g}{ci}" + (" (fixed)" if v.get("fixed") else ""))
        extra = fit.get("extra") or {}
        diag = {k: extra[k] for k in COLLAPSE_KEYS if k in extra}
        rec[name] = {"chi2_red": fit.get("chi2_red"), "params": fit["params"], "at_bound": at,
                     "rmse_log_v": fit.get("rmse_log_v"), "diagnostics": diag,
                     "elapsed_s": fit.get("elapsed_s"), "N": fit.get("N")}
        rows.append([name, fit.get("N"), _f(fit.get("chi2_red"), 2),
                     _f(fit.get("rmse_log_v"), 3), "; ".join(parts), ", ".join(at) or "none",
                     _f(fit.get("elapsed_s"), 0)])
    return rows, rec


def summarise(run, data: Path, walls: list[str], cost: dict, a: argparse.Namespace) -> dict:
    rows, rec = wall_rows(run, data, walls, a.drive)
    mrows, mrec = model_rows(run)
    summary = run.slip.get("summary", {})
    n_in = sum(r["within"] for r in rec.values())
    order = sorted(walls, key=lambda w: rec[w]["v_slip"])
    sp = summary.get("spearman_mae_v_slip") or {}
    kk = mrec.get("kim-kamrin", {})
    diag = kk.get("diagnostics", {})
    gen = sum(r["gen_cpu_s"] for r in rec.values())
    rel = relation(run)
    notes_w = (f"v_slip/V: pipeline (mean of 3 outer bins) ± its block error; LOO: "
               f"{run.slip.get('predictor', {}).get('name')} refit without the wall; "
               f"ratio LOO/measured, within {SLIP_FACTOR}×: {n_in} of {len(walls)}. "
               f"P, I: innermost bin of the pipeline's stress/rheology tables; "
               f"I truth: γ̇ of the first two rings. Slip order: "
               + " < ".join(LABEL[w] for w in order)
               + f". Spearman(MAE, v_slip) {_f(sp.get('rho'), 2)} {sp.get('ci')}; relation "
               f"{rel['form']}, slope {_f(rel['c'], 3)} ± {_f(rel['c_se'], 3)}; LOO slopes "
               f"identified {summary.get('n_loo_identified')} of {len(walls)}. "
               f"Observable ranked first by the slip step: {first_observable(run)}. "
               f"CPU: DEM + rendering.")
    notes_m = (f"One parameter set per model for all {len(walls)} walls; errors = the "
               f"pipeline's block errors. kim-kamrin collapse: RMS of ln μθ^p about the "
               f"master curve {_f(diag.get('rms_before'), 3)} → "
               f"{_f(diag.get('rms_after'), 3)}, between walls "
               f"{_f(diag.get('between_walls_before'), 3)} → "
               f"{_f(diag.get('between_walls_after'), 3)}. Analysis "
               f"{cost['cpu_s']:.0f} CPU s ({cost['wall_s']:.0f} s wall); DEM {gen:.0f} CPU s.")
    tabs = [table(f"Six walls at {a.drive * 100:.2g} cm/s: slip and its leave-one-wall-out "
                  "prediction",
                  ["wall", "v_slip/V", "±", "LOO v_slip/V", "ratio", "≤1.5×", "MAE", "±",
                   "P inner (N/m)", "I inner", "I inner truth", "CPU s"], rows, notes_w),
            table("Rheology fit, one parameter set for the six walls",
                  ["model", "N", "χ²_red", "RMSE ln v", "parameters [95 % interval]",
                   "at a bound (value / 95 % interval)", "fit s"], mrows, notes_m)]
    targets = [target("LOO slip within 1.5×", f"≥ {LOO_NEEDED} of 6",
                      f"{n_in} of {len(walls)}", bool(n_in >= LOO_NEEDED))]
    cmd = "python benchmarks/bench_paper_six.py" + "".join(
        f" --{k.replace('_', '-')} {v}" for k, v in vars(a).items()
        if k in DEFAULTS and v != DEFAULTS[k])
    tag = (SEED_TAG.format(seed=a.seed) if a.seed != DEFAULTS["seed"] else "") + (
        DRIVE_TAG.format(cm_s=a.drive * 100) if a.drive != DRIVE_M_S else "") + (
        BASAL_TAG.format(mu=a.basal_mu) if a.basal_mu is not None else "")
    if not tag:
        kept = other_tables(RESULT_PATH, PACKING_MARK, DRIVE_TAG.split("{")[0],
                            BASAL_TAG.split("{")[0])
        write_result("paper_six", "Paper set, six walls (twin-only)", cmd, tabs + kept,
                     data="twin (DEM runs: truth tables, frames)", targets=targets)
    else:
        add_tables(RESULT_PATH, [{**t, "title": t["title"] + tag, "command": cmd}
                                 for t in tabs], tag)
    return {"walls": rec, "models": mrec, "summary": summary, "order": order, "cost": cost,
            "relation": rel, "comparison": comparison(run)}


def comparison(run) -> dict:
    """The slip step's comparison of observables: the ranking (observable, predictor,
    RMSE of the left-out ln v_slip) and each observable's Spearman ρ with v_slip."""
    comp = run.slip.get("comparison") or {}
    keys = ("rank", "observable", "predictor", "rmse_log_v_slip_loo", "rmse_log_v_loo",
            "n_loo_identified")
    return {"ranking": [{k: r.get(k) for k in keys} for r in comp.get("ranking", [])],
            "spearman": comp.get("spearman", {})}


def first_observable(run) -> str:
    """The first-ranked observable with its ρ(observable, v_slip) and 95 % interval."""
    comp = comparison(run)
    if not comp["ranking"]:
        return "none"
    name = comp["ranking"][0]["observable"]
    sp = comp["spearman"].get(name, {})
    return f"{name} (ρ {_f(sp.get('rho'), 2)} {sp.get('ci')})"


def other_tables(path: Path, *tags: str) -> list[dict]:
    """The tables of the results file ``path`` whose title contains one of ``tags``
    (those of the other packings and drives), kept when the seed-0 tables are
    rewritten."""
    if not path.is_file():
        return []
    return [t for t in json.loads(path.read_text())["tables"]
            if any(tag in t["title"] for tag in tags)]


def add_tables(path: Path, tables: list[dict], tag: str) -> None:
    """Put ``tables`` into the results file ``path`` in place of those whose title ends
    with ``tag``; the file's other tables, command, date and targets stay as they are."""
    if not path.is_file():
        raise SystemExit(f"{path}: run the seed-0 analysis first (its tables head the "
                         f"file); this call adds the tables{tag}")
    doc = json.loads(path.read_text())
    keep = [t for t in doc["tables"] if not t["title"].endswith(tag)]
    stamp = {"date": today(), "machine": machine()}
    doc["tables"] = keep + [{**stamp, **t} for t in tables]
    validate(doc, str(path))
    path.write_text(dumps(doc) + "\n")
    print(f"added {len(tables)} table(s) to {path}")


def relation(run) -> dict:
    """The slip relation fitted on all walls: its chosen form and slope."""
    fit = run.slip.get("fit") or {}
    form = fit.get("form")
    line = (fit.get("forms") or {}).get(form) or {}
    return {"form": form, "c": line.get("c"), "c_se": line.get("c_se"),
            "censored": fit.get("censored"), "dropped": fit.get("dropped")}


def main() -> None:
    ap = run_arguments(__doc__, list(WALLS))
    ap.add_argument("--drive", type=float, default=DRIVE_M_S,
                    help="simulated inner-wall speed (m/s; default the paper's 0.011); the "
                    "frames are recorded in the time of the paper's drive")
    ap.add_argument("--generate-only", action="store_true",
                    help="make the missing DEM runs, analyse nothing")
    a = ap.parse_args()
    data = Path(a.data).resolve()
    for w in a.walls:
        generate(data, w, a.drive, a)
    if a.generate_only:
        return
    run, cost = analyse(data, a.walls, a)
    rec = summarise(run, data, a.walls, cost, a)
    (data / "six_summary.json").write_text(json.dumps(rec, indent=1, default=str))
    print(RESULT_PATH.read_text())


if __name__ == "__main__":
    main()
