"""What the kinematic twin's force test measures: the fit, or the reconciliation's balance.

``tests/plugins/test_forces_twin.py`` solves one mini-cell kinematic twin frame (seed 3)
with the ``photoelastic`` stage (``balance_weight: 0``, ``restarts: 1``) and bounds the
median error of the *reconciled* contact forces (third law plus the per-disk balance
rows of the reconciliation, weight ``reconcile_balance``, default 1) against the twin's
truth. That twin's per-disk forces are not in torque balance, so the reconciled forces
are pulled away from the truth by the balance rows. This script separates the two on
``--seeds`` twin frames: per seed the reconciled median |dalpha| and relative force
error with ``reconcile_balance`` 1 and 0, the same for the one-sided fits (``alpha_side``,
``f_side``), the converged sides and the reconciliation's balance-row weight per unit
``reconcile_balance`` (the mean square-root side weight the balance rows are scaled by:
the same for both rows of a seed; it grows with every side that converges).

``--against DIR`` runs the same measurement on another checkout (``PYTHONPATH=DIR``) in
a subprocess right after this one, so that both appear side by side::

    python benchmarks/twin_reconcile_balance.py [--seeds 0 1 2 3 4] [--against DIR]
        [--label NAME] [--json PATH]

Writes benchmarks/results/twin_reconcile_balance.json (``--json``: another path).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
COLUMNS = ["code", "seed", "reconcile_balance", "contacts", "converged sides",
           "balance-row weight", "median |dalpha| rad", "median rel. force error",
           "one-sided median |dalpha| rad", "one-sided median rel. force error"]


def _truth_frame(directory: Path, seed: int):
    """(experiment, registry, frame 0 with the true positions, its true contacts) of the
    twin test's mini cell (:func:`_demo_frames.frame_inputs`)."""
    from _demo_frames import frame_inputs

    from granlab.core.engine.registry import Registry, make_plugin_manager
    from granlab.core.experiment import load_experiment
    from granlab.plugins.twin import synth

    exp = load_experiment(synth(directory, cell="mini", frames=1, seed=seed))
    reg = Registry(make_plugin_manager())
    return (exp, reg, *frame_inputs(exp, reg, 0))


def _balance_weight(out: pd.DataFrame) -> float:
    """The reconciliation's balance-row weight per unit ``reconcile_balance``: the mean
    over sides of sqrt((w_n + w_t) / 2) with the side weights of
    :func:`~granlab.plugins.force_solver.frame.reconcile_weights` (unloaded disks'
    sides left at their fitted weight)."""
    from granlab.plugins.force_solver.frame import reconcile_weights

    ok = out["converged"].to_numpy() & np.isfinite(out["f_n_sem"].to_numpy())
    w_n, w_t = reconcile_weights(ok, np.zeros(len(out), bool), out["f_n_sem"].to_numpy(),
                                 out["f_t_sem"].to_numpy())
    return float(np.mean(np.sqrt(0.5 * (w_n + w_t))))


def measure(seeds: list[int], label: str) -> list[list]:
    """Rows of :data:`COLUMNS` for this checkout's granlab."""
    from granlab.core.stages import StageContext

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            exp, reg, frame, truth = _truth_frame(Path(tmp) / f"s{seed}", seed)
            for rb in (1.0, 0.0):
                stage = reg.get("force_solver", "photoelastic")(
                    {"balance_weight": 0.0, "restarts": 1, "reconcile_balance": rb})
                ctx = StageContext(experiment=exp)
                stage.prepare(ctx)
                out = stage.process_frame(frame, ctx)
                m = truth.merge(out, on=["i", "j"], suffixes=("_true", ""))
                rows.append([
                    label, seed, rb, len(m), int(m["converged"].sum()),
                    round(_balance_weight(m), 1),
                    round(float(np.median(np.abs(m["alpha"] - m["alpha_true"]))), 4),
                    round(float(np.median(np.abs(m["f"] / m["f_true"] - 1.0))), 4),
                    round(float(np.median(np.abs(m["alpha_side"] - m["alpha_true"]))), 4),
                    round(float(np.median(np.abs(m["f_side"] / m["f_true"] - 1.0))), 4)])
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--against", type=Path, default=None,
                    help="another checkout measured the same way, side by side")
    ap.add_argument("--label", default="this checkout")
    ap.add_argument("--rows-only", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    rows = measure(a.seeds, a.label)
    if a.rows_only:
        print(json.dumps(rows))
        return
    if a.against is not None:
        env = {**os.environ, "PYTHONPATH": str(a.against.resolve())}
        res = subprocess.run([sys.executable, __file__, "--rows-only", "--label",
                              a.against.resolve().name, "--seeds", *map(str, a.seeds)],
                             env=env, cwd=a.against, capture_output=True, text=True,
                             check=True)
        rows += json.loads(res.stdout.strip().splitlines()[-1])
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _results import table, write_result

    note = ("Mini-cell kinematic twin, one frame per seed, stage options of "
            "tests/plugins/test_forces_twin.py (balance_weight 0, restarts 1); errors "
            "against truth/contacts.parquet; balance-row weight in 1 / reduced force units.")
    path = write_result(
        "twin_reconcile_balance",
        "Twin forces: balance rows on and off",
        None, [table("Per seed and reconcile_balance", COLUMNS, rows, note)],
        data="twin (granlab-generated, kinematic mini cell)", path=a.json)
    print(path)
    for r in rows:
        print(r)


if __name__ == "__main__":
    main()
