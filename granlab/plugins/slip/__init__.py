"""Built-in slip predictor ``fluctuation-log``: v_slip from the excess force fluctuation MAE.

The relation is fitted across walls in three forms (see :mod:`.relations`): the paper's
semi-log ``v = a + c ln MAE``, the other semi-log ``ln v = a + c MAE`` and the log-log
``ln v = a + c ln MAE``; the form with the smallest AICc (or AIC) is used, or the one
fixed by the ``form`` option.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
import pandas as pd

from granlab.core.errors import DataError
from granlab.core.hookspecs import hookimpl
from granlab.core.options import StageOptions, option
from granlab.core.stages import SlipPredictor

from .relations import (
    FORMS,
    akaike_weights,
    fit_line,
    form_applicable,
    line_from_dict,
    predict_line,
)

__all__ = ["FluctuationLogPredictor"]


class FluctuationLogPredictor(SlipPredictor):
    """Fit v_slip against MAE across walls (semi-log / log-log, chosen by AICc)."""

    name = "fluctuation-log"
    version = "1"
    description = "v_slip from excess near-wall force fluctuation (MAE), semi-log or log-log"

    class Options(StageOptions):
        form: Literal["auto", "semilog", "exp", "loglog"] = option(
            "auto", "relation: auto (best criterion), semilog v=a+c ln MAE, "
            "exp ln v=a+c MAE, loglog ln v=a+c ln MAE")
        forms: tuple[Literal["semilog", "exp", "loglog"], ...] = option(
            FORMS, "candidate forms compared when form is auto")
        criterion: Literal["aicc", "aic"] = option(
            "aicc", "model-selection criterion (aicc: small-sample AIC)")
        level: float = option(0.9, "probability content of the prediction interval", gt=0, lt=1)
        min_slip_fraction: float = option(
            0.1, "a non-positive semilog prediction is raised to this fraction of the "
            "smallest training slip (and flagged clipped)", gt=0, le=1)

    # -- fit ------------------------------------------------------------------
    def fit(self, table: pd.DataFrame) -> dict[str, Any]:
        mae, v = _columns(table, need_v=True)
        o = self.options
        candidates = (o.form,) if o.form != "auto" else tuple(dict.fromkeys(o.forms))
        fits, skipped = {}, {}
        for form in candidates:
            reason = form_applicable(form, mae, v)
            if reason is None:
                try:
                    fits[form] = fit_line(form, mae, v)
                except ValueError as exc:
                    reason = str(exc)
            if reason is not None:
                skipped[form] = reason
        if not fits:
            raise DataError(
                "fluctuation-log: no slip relation can be fitted: "
                + "; ".join(f"{k}: {r}" for k, r in skipped.items()),
                plugin=self.name, table="slip",
            )
        names = list(fits)
        scores = np.array([getattr(fits[f], o.criterion) for f in names])
        if not np.isfinite(scores).any():  # AICc undefined for n <= 4: fall back to AIC
            scores = np.array([fits[f].aic for f in names])
        if np.isfinite(scores).any():
            weights = akaike_weights(scores)
            best = names[int(np.argmin(np.where(np.isfinite(scores), scores, np.inf)))]
        else:  # two walls: every form passes through both, keep the first candidate
            weights = np.full(len(names), np.nan)
            best = names[0]
            skipped["selection"] = "2 walls: forms not distinguishable, first candidate used"
        forms_out = {}
        best_score = float(np.min(scores))
        for f, w, sc in zip(names, weights, scores):
            d = fits[f].as_dict()
            delta = sc - best_score if np.isfinite(sc) and np.isfinite(best_score) else np.nan
            d.update(weight=float(w), delta=float(delta))
            forms_out[f] = d
        return {
            "form": best,
            "criterion": o.criterion,
            "level": o.level,
            "n": int(mae.size),
            "min_slip_m_s": float(np.min(v)),
            "forms": forms_out,
            "skipped": skipped,
            "experiments": [str(e) for e in table["experiment"]],
        }

    # -- predict --------------------------------------------------------------
    def predict(self, fitted: Mapping[str, Any], table: pd.DataFrame) -> pd.DataFrame:
        mae, _ = _columns(table, need_v=False)
        line = line_from_dict(fitted["forms"][fitted["form"]])
        v, lo, hi = predict_line(line, mae, float(fitted.get("level", self.options.level)))
        floor = self.options.min_slip_fraction * float(fitted["min_slip_m_s"])
        clipped = ~(v > 0)
        v = np.where(clipped, floor, v)
        lo = np.clip(lo, 0.0, None)
        hi = np.maximum(hi, v)
        return pd.DataFrame({
            "experiment": table["experiment"].astype(str).to_numpy(),
            "v_slip_pred": v, "v_slip_lo": lo, "v_slip_hi": hi,
            "clipped": clipped, "form": fitted["form"],
        })


def _columns(table: pd.DataFrame, need_v: bool) -> tuple[np.ndarray, np.ndarray | None]:
    need = ["experiment", "mae"] + (["v_slip"] if need_v else [])
    for col in need:
        if col not in table.columns:
            raise DataError(f"slip table is missing column {col!r}", table="slip", column=col,
                            plugin="fluctuation-log")
    mae = table["mae"].to_numpy(float)
    bad = ~np.isfinite(mae)
    if bad.any():
        exp = table["experiment"].iloc[int(np.flatnonzero(bad)[0])]
        raise DataError(f"MAE of experiment {exp!r} is not finite", table="slip",
                        column="mae", plugin="fluctuation-log")
    v = None
    if need_v:
        v = table["v_slip"].to_numpy(float)
        bad = ~np.isfinite(v)
        if bad.any():
            exp = table["experiment"].iloc[int(np.flatnonzero(bad)[0])]
            raise DataError(f"v_slip of experiment {exp!r} is not finite", table="slip",
                            column="v_slip", plugin="fluctuation-log")
    return mae, v


@hookimpl
def register_slip_predictors(register):
    register(FluctuationLogPredictor)
