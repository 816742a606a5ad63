"""Why granlab's one-sided forces differ from PeGS2's on annulus-pegs2-synth.

PeGS2's adjacency rows are its one-sided per-disk fits; its re-rendered image
(``*_Synthupdate.jpg``) is the sum of each disk's own render. Solving that image disk by
disk should therefore give back each disk's rows. This script compares the two
distributions side by side (the lab's ids do not index its centres file, so no contact
can be matched one to one):

* quantiles q10..q90 of the one-sided normal force of the force-carrying disk-disk sides,
  granlab / PeGS2, and the totals;
* contacts with force on both sides / on one side only, the ratio of a contact's two
  sides (larger / smaller), the number of force-carrying sides per disk;
* |f_t| / f_n quantiles and the fraction of angles at the solver's bound;
* granlab's sides split by disk size (44 / 55 px) and by wall row (``edge``).

Each frame runs through ``granlab analyze`` in ``DIR`` with the default options and once
per ``--variant NAME KEY=VALUE ...`` with those force stage options, so that a cause can
be tested on the whole frames; runs already in ``DIR`` (those ``benchmarks/real_cli.py
--work DIR`` leaves, or an earlier call's) are reused::

    python benchmarks/real_pegs2_sides.py --work DIR [--frames 6 7]
        [--variant balance0 balance_weight=0 --variant rim004 rim_fraction=0.04
         --variant nowall geometry=none ...]
        [--json benchmarks/results/real_pegs2_sides.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "plugins"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _real_data import PEGS2, PEGS2_FMIN_N, pegs2_experiment  # noqa: E402
from _results import write_result  # noqa: E402
from real_cli import analyze, score_pegs2  # noqa: E402

QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)

SUMMARY = ("PeGS2's rows are not in force balance and some are copies; granlab's "
           "balance rows raise its weak sides and its median: docs/real-data.md.")


def pegs2_rows(frame: int) -> pd.DataFrame:
    """PeGS2's adjacency rows of ``frame``: ``i, j, f_t, f_n`` (N), one per side."""
    a = np.loadtxt(PEGS2 / f"Img000{frame}_solved_update-Adjacency.txt", delimiter=",")
    return pd.DataFrame({"i": a[:, 1].astype(int), "j": a[:, 2].astype(int),
                         "f_t": a[:, 3], "f_n": a[:, 4]})


def granlab_sides(c: pd.DataFrame) -> pd.DataFrame:
    """granlab's disk-disk sides of a contacts table with their one-sided fit (``f_side``,
    ``alpha_side``): ``i, j, f_n, f_t`` (N) and ``carrying`` (f_n > PeGS2's fmin)."""
    d = c[c["j"] >= 0]
    fn = d["f_side"].to_numpy() * np.cos(d["alpha_side"].to_numpy())
    ft = d["f_side"].to_numpy() * np.sin(d["alpha_side"].to_numpy())
    return pd.DataFrame({"i": d["i"].to_numpy(), "j": d["j"].to_numpy(), "f_n": fn,
                         "f_t": ft, "alpha": d["alpha_side"].to_numpy(),
                         "carrying": fn > PEGS2_FMIN_N})


def disk_fit(c: pd.DataFrame) -> dict:
    """Per loaded disk of a contacts table (a disk with a one-sided force above fmin):
    the median relative residual of its fit and the quantiles (q25, q50, q75) of its
    one-sided imbalance ``|sum F| / sum |F|`` (all its sides, walls included)."""
    d = per_disk(c)
    d = d[d["f"] > PEGS2_FMIN_N]
    return {"residual_q50": float(np.nanmedian(d["residual"])),
            "imbalance_q": np.quantile(d["imbalance"], (0.25, 0.5, 0.75))}


def per_disk(c: pd.DataFrame) -> pd.DataFrame:
    """Per disk of a contacts table: its fit's relative residual, the sum of its one-sided
    force magnitudes (N) and their imbalance ``|sum F| / sum |F|``."""
    ang = c["beta"].to_numpy() + np.pi + c["alpha_side"].to_numpy()
    f = c["f_side"].to_numpy()
    g = pd.DataFrame({"i": c["i"].to_numpy(), "fx": f * np.cos(ang), "fy": f * np.sin(ang),
                      "f": f, "res": c["residual"].to_numpy()}).groupby("i")
    s = g[["fx", "fy", "f"]].sum()
    return pd.DataFrame({"residual": g["res"].first(), "f": s["f"],
                         "imbalance": np.hypot(s["fx"], s["fy"]) / s["f"].where(s["f"] > 0)})


def split_by_free_imbalance(balanced: pd.DataFrame, free: pd.DataFrame) -> list:
    """Median residual of the balanced fit (``balanced``) and of the free fit
    (``free``, both :func:`per_disk`) for the loaded disks whose free fit's imbalance is
    above / below its median: ``[n, above (balanced, free), below (balanced, free)]``."""
    j = balanced.join(free.add_suffix("_free"), how="inner")
    j = j[(j["f"] > PEGS2_FMIN_N) & (j["f_free"] > PEGS2_FMIN_N)]
    hi = j["imbalance_free"] > j["imbalance_free"].median()
    return [len(j), (float(j["residual"][hi].median()), float(j["residual_free"][hi].median())),
            (float(j["residual"][~hi].median()), float(j["residual_free"][~hi].median()))]


def pair_structure(i: np.ndarray, j: np.ndarray, fn: np.ndarray) -> dict:
    """Contacts (unordered pairs) among the force-carrying sides ``(i, j, fn)``: how many
    have both sides, how many one; the two sides' ratio (larger / smaller) quantiles;
    the force-carrying sides per disk (counts of disks with 1, 2, 3, >= 4)."""
    pairs: dict = {}
    for a, b, v in zip(i, j, fn):
        pairs.setdefault((min(a, b), max(a, b)), []).append(v)
    two = [v for v in pairs.values() if len(v) >= 2]
    ratio = np.array([max(v[:2]) / min(v[:2]) for v in two]) if two else np.array([np.nan])
    per_disk = np.bincount(np.unique(i, return_counts=True)[1], minlength=5)
    one = [v[0] for v in pairs.values() if len(v) == 1]
    same = [v[0] + v[1] for v in two if abs(v[0] - v[1]) <= 1e-9 * max(v[:2])]
    return {"pairs": len(pairs), "both": len(two), "one": len(one),
            "same": len(same), "same_total_N": float(np.sum(same)),
            "one_total_N": float(np.sum(one)), "ratio_q": np.quantile(ratio, QUANTILES),
            "per_disk": [int(per_disk[1]), int(per_disk[2]), int(per_disk[3]),
                         int(per_disk[4:].sum())]}


def frame_rows(frame: int, c: pd.DataFrame, pe: pd.DataFrame, centres: np.ndarray,
               variant: str) -> dict:
    """The comparison rows of one frame (see the module docstring): ``c`` granlab's
    contacts table, ``pe`` PeGS2's rows."""
    gl = granlab_sides(c)
    on = gl[gl["carrying"]]
    q_gl = np.quantile(on["f_n"], QUANTILES)
    q_pe = np.quantile(pe["f_n"], QUANTILES)
    s_gl = pair_structure(on["i"].to_numpy(), on["j"].to_numpy(), on["f_n"].to_numpy())
    s_pe = pair_structure(pe["i"].to_numpy(), pe["j"].to_numpy(), pe["f_n"].to_numpy())
    r_gl = np.abs(on["f_t"].to_numpy()) / on["f_n"].to_numpy()
    r_pe = np.abs(pe["f_t"].to_numpy()) / pe["f_n"].to_numpy()
    rad = np.round(centres[on["i"].to_numpy(), 2])
    edge = centres[on["i"].to_numpy(), 3]
    groups = {}
    for name, m in (("44 px", rad < 50), ("55 px", rad >= 50), ("bulk", edge == 0),
                    ("wall rows", edge != 0)):
        v = on["f_n"].to_numpy()[m]
        groups[name] = (int(m.sum()), float(np.median(v)) if v.size else np.nan,
                        float(v.sum()))
    return {"frame": frame, "variant": variant, "q_gl": q_gl, "q_pe": q_pe,
            "total_gl": float(on["f_n"].sum()), "total_pe": float(pe["f_n"].sum()),
            "n_gl": len(on), "n_pe": len(pe), "s_gl": s_gl, "s_pe": s_pe,
            "tan_gl": np.quantile(r_gl, (0.5, 0.75, 0.9)),
            "tan_pe": np.quantile(r_pe, (0.5, 0.75, 0.9)),
            "bound_gl": float(np.mean(np.abs(on["alpha"]) >= 0.99 * 1.2)),
            "alpha_max_pe": float(np.arctan(r_pe.max())), "groups": groups, **disk_fit(c)}


def run_variant(work: Path, frame: int, variant: str, options: dict) -> Path:
    """``granlab analyze`` of frame ``frame`` with force options ``options`` in
    ``work/variant-frame``; the experiment directory (kept: a rerun reuses it). The key
    ``geometry`` sets the experiment's geometry kind instead (``geometry=none``: the same
    frame without walls, hence without wall contacts, as PeGS2's rows have none)."""
    d = work / (f"pegs2-{frame}" if variant == "default" else f"{variant}-{frame}")
    if not (d / "run").is_dir():
        options = dict(options)
        geometry = options.pop("geometry", None)  # 'none': no walls, so no wall contacts
        cfg = pegs2_experiment(d, frame, solver_options=options)
        if geometry is not None:
            exp = yaml.safe_load((d / "experiment.yaml").read_text())
            exp["geometry"] = {"kind": geometry}
            (d / "experiment.yaml").write_text(yaml.safe_dump(exp, sort_keys=False))
        res = analyze(cfg, d / "run")
        (d / "score.json").write_text(json.dumps(score_pegs2(d, frame, res)))
    return d


def contacts_of(d: Path, frame: int) -> pd.DataFrame:
    return pd.read_parquet(d / "run" / "experiments" / f"pegs2-frame{frame}" /
                           "contacts.parquet")


def _r(v, k=3):
    return round(float(v), k)


def split_table(splits: dict) -> dict:
    cols = ["frame", "variant (free fit)", "loaded disks",
            "residual, free fit unbalanced: balanced / free fit",
            "residual, free fit balanced: balanced / free fit"]
    rows = [[f, v, s[0], f"{s[1][0]:.3f} / {s[1][1]:.3f}", f"{s[2][0]:.3f} / {s[2][1]:.3f}"]
            for (f, v), s in splits.items()]
    return {"title": "Fit residual of the default (balanced) fit, by the imbalance of the "
                     "fit without balance rows", "columns": cols, "rows": rows,
            "notes": "Loaded disks split at the median imbalance |sum F| / sum |F| of "
                     "their one-sided forces fitted without balance rows; median relative "
                     "residual of each disk's fit with (balanced) and without them."}


def tables(rows: list[dict], scores: dict) -> list[dict]:
    qcols = ["frame", "variant", "sides granlab", "sides PeGS2"] + \
        [f"q{int(100 * q)} ratio" for q in QUANTILES] + ["total ratio",
                                                        "PeGS2 q50 (mN)", "converged",
                                                        "disk residual q50",
                                                        "imbalance q25 / q50 / q75",
                                                        "angles at bound"]
    qrows = [[r["frame"], r["variant"], r["n_gl"], r["n_pe"],
              *[_r(a / b) for a, b in zip(r["q_gl"], r["q_pe"])],
              _r(r["total_gl"] / r["total_pe"]), _r(1e3 * r["q_pe"][2], 4),
              _r(scores[(r["frame"], r["variant"])]["converged"]), _r(r["residual_q50"]),
              " / ".join(f"{v:.3f}" for v in r["imbalance_q"]), _r(r["bound_gl"])]
             for r in rows]
    pcols = ["frame", "variant", "code", "contacts with force", "both sides",
             "one side", "one-side total (N)", "side ratio q50", "side ratio q90",
             "disks with 1 / 2 / 3 / >=4 force sides", "|f_t|/f_n q50 / q75 / q90",
             "pairs with identical sides", "their total (N)"]
    prows = []
    for r in rows:
        for code, s, t in (("granlab", r["s_gl"], r["tan_gl"]), ("PeGS2", r["s_pe"],
                                                                   r["tan_pe"])):
            if code == "PeGS2" and r["variant"] != rows[0]["variant"]:
                continue
            prows.append([r["frame"], r["variant"], code, s["pairs"], s["both"], s["one"],
                          _r(s["one_total_N"], 4), _r(s["ratio_q"][2]), _r(s["ratio_q"][4]),
                          " / ".join(str(v) for v in s["per_disk"]),
                          " / ".join(f"{v:.3f}" for v in t), s["same"],
                          _r(s["same_total_N"], 4)])
    gcols = ["frame", "variant", "group", "granlab sides", "median f_n (mN)",
             "total f_n (N)"]
    grows = [[r["frame"], r["variant"], g, n, _r(1e3 * m, 4), _r(t, 4)]
             for r in rows for g, (n, m, t) in r["groups"].items()]
    return [
        {"title": "One-sided normal force quantiles, granlab / PeGS2 (force-carrying "
                  "disk-disk sides)", "columns": qcols, "rows": qrows,
         "notes": "Sides with f_n above PeGS2's fmin (1e-6 N); granlab's one-sided fits "
                  "(f_side, alpha_side); PeGS2: its adjacency rows. Whole frames. Disk "
                  "residual: median relative residual of the loaded disks' fits; "
                  "imbalance: |sum F| / sum |F| of each loaded disk's one-sided forces; "
                  "angles at bound: |alpha_side| >= 0.99 x 1.2 rad."},
        {"title": "Contact structure of the force-carrying sides", "columns": pcols,
         "rows": prows, "notes": "A contact is an unordered pair; 'one side': only one "
                                 "of its two disks carries force there. Side ratio: "
                                 "larger / smaller of the two sides. Identical sides: "
                                 "both sides of a contact equal to 1e-9 (copies; two "
                                 "independent fits would not agree so)."},
        {"title": "granlab's force-carrying sides by disk size and wall row",
         "columns": gcols, "rows": grows,
         "notes": "PeGS2's ids do not index its centres, so its rows cannot be split "
                  "this way."},
    ]


def parse_variant(items: list[str]) -> tuple[str, dict]:
    name, opts = items[0], {}
    for kv in items[1:]:
        k, v = kv.split("=", 1)
        opts[k] = yaml.safe_load(v)
    return name, opts


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--frames", type=int, nargs="*", default=[6, 7])
    ap.add_argument("--variant", nargs="+", action="append", default=[],
                    metavar="NAME KEY=VALUE")
    ap.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" /
                    "real_pegs2_sides.json")
    a = ap.parse_args(argv)
    variants = [("default", {})] + [parse_variant(v) for v in a.variant]
    rows, scores, splits = [], {}, {}
    for name, opts in variants:
        for frame in a.frames:
            d = run_variant(a.work, frame, name, opts)
            centres = np.loadtxt(PEGS2 / f"Img000{frame}_centers.txt", delimiter=",")
            rows.append(frame_rows(frame, contacts_of(d, frame),
                                   pegs2_rows(frame), centres, name))
            if opts.get("balance_weight") == 0:
                splits[(frame, name)] = split_by_free_imbalance(
                    per_disk(contacts_of(a.work / f"pegs2-{frame}", frame)),
                    per_disk(contacts_of(d, frame)))
            score = d / "score.json"
            if not score.is_file() and name == "default":  # a real_cli.py run
                score = a.work / f"part-pegs2-{frame}.json"
            scores[(frame, name)] = json.loads(score.read_text()) if score.is_file() \
                else {"converged": np.nan}
    cmd = "python benchmarks/real_pegs2_sides.py --work DIR" + "".join(
        " --variant " + " ".join([n] + [f"{k}={v}" for k, v in o.items()])
        for n, o in variants[1:])
    path = write_result("real_pegs2_sides", "Real PeGS2 frames: granlab's and PeGS2's "
                        "force-carrying sides compared", cmd,
                        tables(rows, scores) + ([split_table(splits)] if splits else []),
                        data="real: annulus-pegs2-synth", path=a.json, summary=SUMMARY)
    print(path)
    return {"rows": rows}


if __name__ == "__main__":
    main()
