"""Wall contacts from the real wall outline on digital-twin DEM frames (issue 5).

For each wall (experiment of a twin demo set, DEM mode) and frame, with the truth
positions as the trajectories, the ``photoelastic`` stage with ``wall_outline`` off (plain
circles, radial normals) and on, scored against ``truth/contacts.parquet``:

- detection of the wall contacts (codes -1 inner, -2 outer): true, missed, spurious and
  |Δβ| of the matched ones (a detected side matches the true side of the same disk and
  wall with the nearest β, within 0.5 rad);
- the fit started at the truth (detected contacts, true (f, α) of the matched sides,
  restarts 0): relative residual of the disks that touch a wall in the truth;
- the stage itself: converged fraction, converged-but-wrong (a converged disk with a
  matched true side > 5 % of the median true force off by > 10 %, one-sided), median
  relative error of the reconciled force over matched sides, CPU seconds per frame.

    python benchmarks/bench_forces_walls.py DEMO_DIR [--walls SI smooth] [--frames 0 80]
        [--json out.json]

``--json`` keeps every number of every run; the summary over the frames (median and
range, outline off and on) goes to benchmarks/results/forces_walls.json.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from _demo_frames import (
    demo_args,
    demo_frames,
    detected_contacts,
    finish_record,
    new_record,
    residual_from_sides,
    timed_solve,
)
from _results import table, write_result

from granlab.core.stages import FrameData


def match_sides(i, j, beta, truth: pd.DataFrame, max_dbeta: float = 0.5) -> np.ndarray:
    """For each true side, the index of the detected side (arrays ``i``, ``j``, ``beta``,
    particle ids) of the same disk and other with the nearest β, or -1; each detected
    side used once."""
    out = np.full(len(truth), -1)
    by_key: dict = {}
    for k, key in enumerate(zip(i, j)):
        by_key.setdefault((int(key[0]), int(key[1])), []).append(k)
    used: set = set()
    for t, (ti, tj, tb) in enumerate(zip(truth["i"], truth["j"], truth["beta"])):
        cand = [k for k in by_key.get((int(ti), int(tj)), []) if k not in used]
        if not cand:
            continue
        d = np.abs(np.angle(np.exp(1j * (np.asarray(beta)[cand] - tb))))
        if d.min() <= max_dbeta:
            out[t] = cand[int(np.argmin(d))]
            used.add(int(out[t]))
    return out


def detection(i, j, beta, truth: pd.DataFrame) -> dict:
    res = {}
    for code, name in ((-1, "inner"), (-2, "outer")):
        tw = truth[truth["j"] == code].reset_index(drop=True)
        sel = np.flatnonzero(np.asarray(j) == code)
        m = match_sides(np.asarray(i)[sel], np.asarray(j)[sel], np.asarray(beta)[sel], tw)
        ok = m >= 0
        db = np.abs(np.angle(np.exp(1j * (np.asarray(beta)[sel][m[ok]] - tw["beta"][ok]))))
        res[name] = {"true": int(len(tw)), "missed": int((~ok).sum()),
                     "spurious": int(sel.size - ok.sum()),
                     "median_abs_dbeta": float(np.median(db)) if db.size else float("nan"),
                     "p90_abs_dbeta": float(np.quantile(db, 0.9)) if db.size else float("nan")}
    return res


def truth_start(stage, exp, frame: FrameData, truth: pd.DataFrame) -> tuple[pd.Series, dict]:
    """Relative residual per disk (particle id) of the fit started at the truth, and the
    detection counts, with the stage's contact detection."""
    d, fringe, unit, cl = detected_contacts(stage, exp, frame)
    ids = d["particle"].to_numpy()
    ci = ids[cl.disk]
    cj = np.where(cl.other >= 0, ids[np.maximum(cl.other, 0)], cl.other)
    m = match_sides(ci, cj, cl.beta, truth)
    f_true = np.full(cl.disk.size, 0.0)
    a_true = np.zeros(cl.disk.size)
    f_true[m[m >= 0]] = truth["f"].to_numpy()[m >= 0]
    a_true[m[m >= 0]] = truth["alpha"].to_numpy()[m >= 0]
    res = residual_from_sides(stage, exp, d, fringe, unit, cl, f_true, a_true)
    return pd.Series(res, index=ids), detection(ci, cj, cl.beta, truth)


def score(c: pd.DataFrame, truth: pd.DataFrame) -> dict:
    m = match_sides(c["i"].to_numpy(), c["j"].to_numpy(), c["beta"].to_numpy(), truth)
    ok = m >= 0
    t = truth[ok].reset_index(drop=True)
    p = c.iloc[m[ok]].reset_index(drop=True)
    keep = t["f"] > 1e-3 * truth["f"].median()
    rel = (np.abs(p["f"] - t["f"]) / t["f"])[keep]
    rel_side = (np.abs(p["f_side"] - t["f"]) / t["f"])[keep]
    conv = c.groupby("i")["converged"].first()
    big = (t["f"] > 0.05 * truth["f"].median())[keep]
    off = (rel_side[big] > 0.1).groupby(t.loc[keep, "i"][big]).any()
    wrong = off[off].index.intersection(conv[conv].index)
    wall_disks = truth.loc[truth["j"] < 0, "i"].unique()
    return {"disks": int(conv.size), "converged": float(conv.mean()),
            "converged_wall_disks": float(conv.reindex(wall_disks).mean()),
            "converged_but_wrong": float(len(wrong) / conv.size),
            "true_sides_unmatched": int((~ok).sum()),
            "median_rel_force_error": float(rel.median()),
            "median_rel_force_error_side": float(rel_side.median())}


def one(cls, exp, frame, truth, outline: bool) -> dict:
    stage = cls({"figure_frame": -1, "wall_outline": outline})
    res, det = truth_start(stage, exp, frame, truth)
    wall_disks = truth.loc[truth["j"] < 0, "i"].unique()
    rw = res.reindex(wall_disks)
    c, cpu = timed_solve(stage, exp, frame)
    s = score(c, truth)
    s.update(detection=det, wall_disks=int(len(wall_disks)),
             truth_start_wall_residual_median=float(np.nanmedian(rw)),
             truth_start_wall_converged=float((rw <= stage.options.max_residual).mean()),
             truth_start_converged=float((res <= stage.options.max_residual).mean()),
             cpu_s=cpu)
    return s


def main() -> None:
    a = demo_args(__doc__, [0, 80])
    out = new_record()
    for cls, wall, fr, exp, frame, truth in demo_frames(a):
        for outline in (False, True):
            s = one(cls, exp, frame, truth, outline)
            s.update(wall=wall, frame=fr, wall_outline=outline)
            out["runs"].append(s)
            print(json.dumps(s), flush=True)
    finish_record(out, a.json)
    write_page_result(out["runs"])


def write_page_result(runs: list[dict]) -> None:
    """Median (range) over the frames of each score, ``wall_outline`` off and on."""
    quantities = (("converged", "converged"), ("wall disks converged", "converged_wall_disks"),
                  ("wall disks' residual from the truth", "truth_start_wall_residual_median"),
                  ("converged but wrong", "converged_but_wrong"),
                  ("reconciled median force error", "median_rel_force_error"),
                  ("CPU s per frame", "cpu_s"))

    def summary(outline: bool, key: str) -> str:
        x = np.array([s[key] for s in runs if s["wall_outline"] is outline], float)
        return f"{np.nanmedian(x):.3g} ({np.nanmin(x):.3g}–{np.nanmax(x):.3g})"

    n = sum(1 for s in runs if s["wall_outline"])
    rows = [[name, summary(False, key), summary(True, key)] for name, key in quantities]
    write_result("forces_walls", "Force solver, DEM twin frames: wall contacts", None, [
        table(f"{n} frames: median (range), circles → wall outline",
              ["quantity", "`wall_outline` off", "on (default)"], rows,
              "Off: walls as circles; on: the catalogue outline, rotation estimated per "
              "frame. Wrong: a true side > 5 % of the median force off by > 10 %.")],
        data="twin demo set (granlab-generated), true positions")


if __name__ == "__main__":
    main()
