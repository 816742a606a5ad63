"""The ``photoelastic`` solver's neighbour pass on digital-twin frames (issue 5).

For each wall (experiment of a twin demo set) and frame: the truth positions as the
trajectories, the stage's ``process_frame`` with ``neighbour_pass`` off and on (and with
each ``--restarts`` value for the pass), scored against ``truth/contacts.parquet``:
converged fraction of the disks, median relative force error (reconciled ``f`` and
one-sided ``f_side``) and median |Δα| over the true sides, CPU seconds of the solve,
"converged but wrong" (a converged disk with a true side of > 5 % of the median true force
off by > 10 % one-sided) and the ceiling: the converged fraction when every disk is started
at the truth (restarts 0).

    python benchmarks/bench_forces_neighbours.py DEMO_DIR [--walls SI smooth]
        [--frames 0 4] [--restarts 12 0] [--json out.json]

``--json`` keeps every number of every run; the per-frame summary goes to
benchmarks/results/forces_neighbours.json for the results page.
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


def score(c: pd.DataFrame, truth: pd.DataFrame) -> dict:
    m = truth.merge(c, on=["i", "j"], suffixes=("_true", ""))
    m = m[m["f_true"] > 1e-3 * m["f_true"].median()]
    m = m.reset_index(drop=True)
    rel = np.abs(m["f"] - m["f_true"]) / m["f_true"]
    rel_side = np.abs(m["f_side"] - m["f_true"]) / m["f_true"]
    conv = c.groupby("i")["converged"].first()
    big = m["f_true"] > 0.05 * m["f_true"].median()
    off = (rel_side[big] > 0.1).groupby(m.loc[big, "i"]).any()
    wrong = off[off].index.intersection(conv[conv].index)
    return {"disks": int(conv.size), "converged": float(conv.mean()),
            "converged_but_wrong": float(len(wrong) / conv.size),
            "true_sides_matched": int(len(m)), "median_rel_force_error": float(rel.median()),
            "median_rel_force_error_side": float(rel_side.median()),
            "median_abs_dalpha_rad": float(np.abs(m["alpha"] - m["alpha_true"]).median())}


def truth_start(stage, exp, frame: FrameData, truth: pd.DataFrame) -> pd.Series:
    """Per disk (particle id): does the fit started at the truth (the detected contacts,
    true (f, α) where a true side exists, restarts 0) converge? The ceiling of any
    initial-guess improvement on this frame."""
    d, fringe, unit, cl = detected_contacts(stage, exp, frame)
    ids = d["particle"].to_numpy()
    tt = {(int(a), int(b)): (f, al) for a, b, f, al in
          zip(truth["i"], truth["j"], truth["f"], truth["alpha"])}
    keys = [(int(ids[i]), int(ids[j]) if j >= 0 else int(j)) for i, j in zip(cl.disk, cl.other)]
    f_true = np.array([tt.get(k, (0.0, 0.0))[0] for k in keys])
    a_true = np.array([tt.get(k, (0.0, 0.0))[1] for k in keys])
    res = residual_from_sides(stage, exp, d, fringe, unit, cl, f_true, a_true)
    return pd.Series(np.isfinite(res) & (res <= stage.options.max_residual), index=ids)


def run(stage_cls, exp, frame: FrameData, options: dict) -> tuple[pd.DataFrame, float]:
    return timed_solve(stage_cls({"figure_frame": -1, **options}), exp, frame)


def main() -> None:
    a = demo_args(__doc__, [0, 4], restarts={"nargs": "+", "type": int, "default": [12]})
    out = new_record()
    for cls, wall, fr, exp, frame, truth in demo_frames(a):
        oracle = truth_start(cls({}), exp, frame, truth)
        loaded = truth.groupby("i")["f"].max() > 0.05 * truth["f"].median()
        variants = [("off", {"neighbour_pass": False})] + [
            (f"on_r{r}", {"neighbour_pass": True, "neighbour_restarts": r})
            for r in a.restarts]
        for label, opts in variants:
            c, cpu = run(cls, exp, frame, opts)
            s = score(c, truth)
            conv = c.groupby("i")["converged"].first()
            fit = oracle[oracle].index
            s.update(converged_from_truth=float(oracle.mean()),
                     converged_of_truth_fittable=float(conv.reindex(fit).mean()),
                     unloaded_disks=int(len(conv) - loaded.reindex(conv.index,
                                                                  fill_value=False).sum()),
                     wall=wall, frame=fr, variant=label, cpu_s=cpu,
                     ms_per_disk=1e3 * cpu / max(s["disks"], 1))
            out["runs"].append(s)
            print(json.dumps(s), flush=True)
    finish_record(out, a.json)
    write_page_result(out["runs"])


def write_page_result(runs: list[dict]) -> None:
    """One row per wall and frame: the ceiling, then converged, converged of the fittable
    disks and CPU s for each variant (pass off, then on with each restart count)."""
    labels = list(dict.fromkeys(s["variant"] for s in runs))
    frames: dict[tuple, dict] = {}
    for s in runs:
        frames.setdefault((s["wall"], s["frame"]), {})[s["variant"]] = s

    def each(v: dict, key: str, fmt: str) -> str:
        return " / ".join(format(v[k][key], fmt) if k in v else "—" for k in labels)

    rows = [[w, fr, next(iter(v.values()))["disks"],
             f"{next(iter(v.values()))['converged_from_truth']:.3f}",
             each(v, "converged", ".3f"), each(v, "converged_of_truth_fittable", ".3f"),
             each(v, "cpu_s", ".2f")] for (w, fr), v in frames.items()]
    write_result("forces_neighbours", "Force solver, DEM twin frames: neighbour pass", None, [
        table(f"Per frame; variants {' / '.join(labels)}",
              ["wall", "frame", "disks", "from the truth", "converged", "of the fittable",
               "CPU s"], rows,
              "From the truth: converged fraction when every disk starts at its true forces "
              "(restarts 0); fittable: those disks. on_rN: the pass with N restarts.")],
        data="twin demo set (granlab-generated), true positions")


if __name__ == "__main__":
    main()
