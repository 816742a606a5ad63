"""Report sections of the wall: force fluctuations (paper Fig. 6) and slip prediction.

``fluctuations``: F(Δr) of every wall with its linear fit over the inner region, the
extrapolation into the outer (excess) region, shaded, and the MAE per wall.
``slip``: v_slip against MAE with the fitted relation, its prediction band and the
leave-one-wall-out predictions; the LOO error table; measured v(Δr) against the model
run with the predicted (no velocity measured) and with the measured slip.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from granlab.core.stages import ReportSection

from .common import arr, color, column, diameter, figure, fmt, md_table, positive

#: axis labels in words for the fluctuation columns
FLUCTUATION_LABELS = {
    "F_norm": "fringe-intensity fluctuation F / ⟨I⟩",
    "F": "fringe-intensity fluctuation F (grey levels)",
}


def _region(value: Any, x: np.ndarray) -> list[float] | None:
    if value is None or not x.size:
        return None
    if isinstance(value, (int, float)):
        return [float(value), float(np.nanmax(x))]
    return [float(value[0]), float(value[1])]


def _fit_line(x_d: np.ndarray, dr_m: np.ndarray, y: np.ndarray, fl: Mapping[str, Any],
              inner: list[float] | None) -> tuple[np.ndarray | None, str]:
    """The linear fit F'(Δr) on the profile's points and what its x unit was."""
    m = np.isfinite(y)
    if inner is not None:
        m &= (x_d >= inner[0]) & (x_d <= inner[1])
    slope, icpt = fl.get("slope"), fl.get("intercept")
    if fl.get("slope_per_d") is not None and icpt is not None:
        return icpt + fl["slope_per_d"] * x_d, "fit of the fluctuation step (Δr in d)"
    if slope is not None and icpt is not None and m.any():  # unit not stated: the better one
        cands = {"d": icpt + slope * x_d, "m": icpt + slope * dr_m}
        best = min(cands, key=lambda k: float(np.nanmean((cands[k][m] - y[m]) ** 2)))
        return cands[best], f"fit of the fluctuation step (Δr in {best})"
    if m.sum() >= 2:
        c = np.polyfit(x_d[m], y[m], 1)
        return np.polyval(c, x_d), "refit by the report over the inner region"
    return None, "none"


class FluctuationsSection(ReportSection):
    """F(Δr) with the inner linear fit, the excess region and the MAE."""

    name = "fluctuations"
    version = "1"
    order = 50
    title = "Force fluctuations"
    description = "F(Δr) with linear fits and the excess region; MAE per wall"

    def build(self, results: Any) -> dict[str, Any] | None:
        exps = []
        for name in results.experiments:
            prof = results.table(name, "fluctuation_profile")
            fl = results.results(name).get("fluctuations") or {}
            if prof is None:
                continue
            d = diameter(results, name)
            x_d, dr = prof["dr"].to_numpy(float) / d, prof["dr"].to_numpy(float)
            ycol = fl.get("column") or (
                "F_norm" if np.isfinite(prof["F_norm"].to_numpy(float)).any() else "F")
            y = prof[ycol].to_numpy(float)
            inner = _region(fl.get("inner_region_d"), x_d)
            outer = _region(fl.get("outer_region_d"), x_d)
            line, source = _fit_line(x_d, dr, y, fl, inner)
            mae_check = None
            if line is not None and outer is not None:
                sel = (x_d >= outer[0]) & (x_d <= outer[1]) & np.isfinite(y)
                mae_check = float(np.mean(np.abs(line[sel] - y[sel]))) if sel.any() else None
            exps.append({"name": name, "column": ycol, "dr_d": x_d.tolist(),
                         "F": column(prof, ycol), "line": None if line is None else
                         [float(v) for v in line], "line_source": source,
                         "inner_region_d": inner, "outer_region_d": outer,
                         "mae": fl.get("mae"), "mae_from_line": mae_check,
                         "mae_sem": fl.get("mae_sem"), "mae_noise": fl.get("mae_noise"),
                         "mae_debiased": fl.get("mae_debiased"),
                         "mae_debiased_sem": fl.get("mae_debiased_sem")})
        if not exps:
            return None
        return {"experiments": exps, "summary": {"mae": {e["name"]: e["mae"] for e in exps}}}

    def figures(self, data: Mapping[str, Any]) -> dict[str, Any]:
        exps = data["experiments"]
        fig, axes = figure(len(exps) + 1, ncols=3, panel_size=(3.4, 2.7))
        for i, (ax, e) in enumerate(zip(axes, exps)):
            x, y = arr(e["dr_d"]), arr(e["F"])
            if e["outer_region_d"]:
                ax.axvspan(*e["outer_region_d"], color="0.85", lw=0)
            ax.plot(x, y, "o", ms=2.5, color=color(i))
            if e["line"] is not None:
                line = arr(e["line"])
                inner = e["inner_region_d"] or [float(np.nanmin(x)), float(np.nanmax(x))]
                sel = (x >= inner[0]) & (x <= inner[1])
                ax.plot(x[sel], line[sel], "-", color="k", lw=1)
                ax.plot(x[x >= inner[1]], line[x >= inner[1]], "--", color="k", lw=1)
            ax.set_title(f"wall {e['name']}: MAE = {fmt(e['mae'], 3)}")
            ax.set_xlabel("distance from the inner wall, Δr / d")
            ax.set_ylabel(FLUCTUATION_LABELS.get(e.get("column") or "", e.get("column") or "F"))
        ax = axes[-1]
        names = [e["name"] for e in exps]
        mae = arr([e["mae"] for e in exps])
        sem = np.nan_to_num(arr([e.get("mae_sem") for e in exps]))
        low = np.minimum(sem, 0.9 * np.nan_to_num(mae))  # a log axis: stop above zero
        ax.bar(range(len(names)), np.where(mae > 0, mae, np.nan), yerr=[low, sem],
               capsize=3, color=[color(i) for i in range(len(names))])
        ax.set_xticks(range(len(names)), names, rotation=45, ha="right")
        ax.set_yscale("log")
        ax.set_ylabel("MAE ± sem")
        ax.set_title("excess fluctuation near the outer wall")
        return {"profiles": fig}

    def markdown(self, data: Mapping[str, Any]) -> str:
        rows = [(e["name"], e["mae"], e.get("mae_sem"), _ratio(e["mae"], e.get("mae_noise")),
                 e.get("mae_debiased"), e.get("mae_debiased_sem"), e["mae_from_line"],
                 _rng(e["inner_region_d"]), _rng(e["outer_region_d"]), e["line_source"])
                for e in data["experiments"]]
        return ("F: normalised standard deviation of the fringe intensity in rings; "
                "MAE = ⟨|F′ − F|⟩ over the shaded outer region, F′ the inner linear fit. "
                "± sem: its standard error (frame replicates and their autocorrelation); MAE / "
                "noise: the "
                "MAE over the MAE that noise of the measured size alone gives around the "
                "line (near 1: the excess is not resolved); noise-debiased: the MAE with "
                "the part that this run's noise adds to each ring's |F′ − F| taken out "
                "(docs/uncertainties.md), and its standard error.\n\n"
                + md_table(["experiment", "MAE", "± sem", "MAE / noise", "noise-debiased",
                            "± sem", "MAE (redrawn line)", "inner region (d)",
                            "outer region (d)", "line"], rows))


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def _interval(lo: float | None, hi: float | None) -> str:
    return "–" if lo is None or hi is None else f"{fmt(lo, 3)} to {fmt(hi, 3)}"


def _rng(r: list[float] | None) -> str:
    return "–" if not r else f"{r[0]:.3g}–{r[1]:.3g}"


_CRIT = {"aicc": "AICc", "aic": "AIC"}
_WALL_KEYS = ("experiment", "mae", "v_slip", "v_slip_sem", "v_slip_pred", "v_slip_lo",
              "v_slip_hi", "identified", "v_slip_loo", "v_slip_loo_lo", "v_slip_loo_hi",
              "slip_factor", "loo_form", "loo_clipped", "loo_identified", "rmse_log_v_loo",
              "rmse_log_v_ref", "rmse_ratio", "v_outer_factor_loo", "v_outer_factor_ref",
              "v_outer_measured")


class SlipSection(ReportSection):
    """v_slip against MAE, the fitted relation, leave-one-wall-out predictions."""

    name = "slip"
    version = "4"  # 4: packings of one wall left out together
    order = 60
    title = "Slip prediction"
    description = "v_slip vs MAE with the fitted relation and LOO predictions; LOO errors"

    def build(self, results: Any) -> dict[str, Any] | None:
        slip = results.slip()
        if not slip:
            return None
        walls = [{k: w.get(k) for k in _WALL_KEYS if k in w} for w in slip.get("walls") or []]
        data = {"status": slip.get("status"), "reason": slip.get("reason"),
                "predictor": slip.get("predictor"), "model": slip.get("model"),
                "fit": slip.get("fit"), "curve": slip.get("curve"), "walls": walls,
                "summary": slip.get("summary") or {}, "profiles": []}
        prof_path = results.dir / "slip" / "loo_profiles.parquet"
        if prof_path.is_file():
            import pandas as pd

            prof = pd.read_parquet(prof_path)
            for exp, g in prof.groupby("experiment", sort=False):
                d = diameter(results, str(exp))
                data["profiles"].append({
                    "name": str(exp), "dr_d": column(g.assign(x=g["dr"] / d), "x"),
                    **{c: column(g, c) for c in ("v_measured", "v_sem", "v_loo", "v_ref")}})
        return data

    def figures(self, data: Mapping[str, Any]) -> dict[str, Any]:
        if data.get("status") != "ok":
            return {}
        out = {}
        fig, (ax,) = figure(1, panel_size=(5.5, 4.0))
        curve = data.get("curve")
        if curve:
            x = arr(curve["mae"])
            ax.fill_between(x, arr(curve["v_slip_lo"]), arr(curve["v_slip_hi"]), color="0.85",
                            lw=0, label="prediction interval")
            ax.plot(x, arr(curve["v_slip_pred"]), "k-", lw=1.2,
                    label=f"fit ({data['fit']['form']})" if data.get("fit") else "fit")
        ys = []
        for i, w in enumerate(data["walls"]):
            sem = w.get("v_slip_sem") or 0.0  # a log axis: the lower bar stops at v/10
            ax.errorbar([w["mae"]], [w["v_slip"]], yerr=[[min(sem, 0.9 * w["v_slip"])], [sem]],
                        fmt="o", color=color(i), ms=5, label=f"wall {w['experiment']}")
            ys += [w["v_slip"], w.get("v_slip_loo")]
            if w.get("v_slip_loo") is not None:
                lo, hi = w.get("v_slip_loo_lo") or w["v_slip_loo"], w.get("v_slip_loo_hi")
                hi = hi if hi is not None else w["v_slip_loo"]
                yerr = [[w["v_slip_loo"] - lo], [hi - w["v_slip_loo"]]]
                ax.errorbar([w["mae"]], [w["v_slip_loo"]], yerr=yerr, fmt="x", color=color(i),
                            ms=6, capsize=2, lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")  # slips span decades; the band must not flatten the points
        from matplotlib.ticker import NullFormatter

        ax.xaxis.set_minor_formatter(NullFormatter())  # overlapping minor labels
        pos = [y for y in ys if y is not None and y > 0]
        if pos:
            ax.set_ylim(min(pos) / 5, max(pos) * 5)
        ax.set_xlabel("excess force fluctuation near the outer wall, MAE")
        ax.set_ylabel("wall slip v_slip (m/s)")
        ax.set_title("slip against MAE: measured (o), predicted leaving the wall out (x)")
        ax.legend(ncols=2)
        out["slip_mae"] = fig
        profs = data.get("profiles") or []
        if profs:
            fig2, axes = figure(len(profs), ncols=3, panel_size=(3.4, 2.7))
            for ax, p in zip(axes, profs):
                x, v, s = positive(arr(p["dr_d"]), arr(p["v_measured"]), arr(p["v_sem"]))
                ax.errorbar(x, v, yerr=np.nan_to_num(s), fmt="o", ms=2.5, color="k", lw=0.7,
                            label="measured")
                for key, style, lab in (("v_ref", "-", "model, measured slip"),
                                        ("v_loo", "--", "model, predicted slip")):
                    px, pv = positive(arr(p["dr_d"]), arr(p[key]))
                    ax.plot(px, pv, style, lw=1.2, label=lab)
                ax.set_yscale("log")
                ax.set_title(f"wall {p['name']}")
                ax.set_xlabel("distance from the inner wall, Δr / d")
                ax.set_ylabel("speed v (m/s)")
            axes[0].legend()
            out["loo_profiles"] = fig2
        return out

    def markdown(self, data: Mapping[str, Any]) -> str:
        if data.get("status") != "ok":
            return f"Slip prediction skipped: {data.get('reason')}."
        fit, parts = data.get("fit") or {}, []
        pred = data.get("predictor") or {}
        crit = _CRIT.get(fit.get("criterion"), fit.get("criterion"))
        parts.append(f"Predictor `{pred.get('name')}`; relation chosen: "
                     f"**{fit.get('form')}** by {crit} "
                     f"({fit.get('n')} walls), prediction intervals at "
                     f"{fmt(fit.get('level'))}.")
        forms = fit.get("forms") or {}
        if forms:
            parts.append(md_table(
                ["form", "a", "± se", "c", "± se", "s", "AIC", "AICc", "Δ", "weight"],
                [(f, d.get("a"), d.get("a_se"), d.get("c"), d.get("c_se"), d.get("s"),
                  d.get("aic"), d.get("aicc"), d.get("delta"), d.get("weight"))
                 for f, d in sorted(forms.items())]))
        parts.append("semilog: v = a + c ln MAE; exp: ln v = a + c MAE; loglog: "
                     "ln v = a + c ln MAE (v in m/s).")
        parts.append("### Leave-one-wall-out")
        parts.append(md_table(
            ["wall", "MAE", "v_slip", "LOO v_slip", "interval", "factor", "RMSE ln v (LOO)",
             "RMSE ln v (measured slip)", "ratio", "v outer factor (LOO)"],
            [(w["experiment"], w.get("mae"), w.get("v_slip"), w.get("v_slip_loo"),
              _interval(w.get("v_slip_loo_lo"), w.get("v_slip_loo_hi")),
              w.get("slip_factor"), w.get("rmse_log_v_loo"), w.get("rmse_log_v_ref"),
              w.get("rmse_ratio"), w.get("v_outer_factor_loo")) for w in data["walls"]]))
        parts.append(_given_table(pred.get("name"), data.get("model") or {}))
        s = data.get("summary") or {}
        model = (data.get("model") or {}).get("name", "–")
        if "n_slip_within_factor" in s:
            parts.append(f"- LOO slip within a factor {fmt(s.get('slip_factor_target'))}: "
                         f"**{s['n_slip_within_factor']} of {s['n_walls']}** walls "
                         f"(median factor {fmt(s.get('slip_factor_median'))}).")
        if "n_loo_identified" in s:
            full = [w.get("identified") for w in data["walls"] if "identified" in w]
            on_all = ("" if not full else
                      f" (the fit to all walls: {'yes' if full[0] else 'no'})")
            parts.append(f"- Left-out fits whose slope differs from zero (t test at the "
                         f"interval level): **{s['n_loo_identified']} of {s['n_walls']}**"
                         f"{on_all}; a fit whose slope does not differ from zero predicts "
                         "by extrapolating a slope its walls do not determine.")
        rank = s.get("spearman_mae_v_slip") or {}
        if rank.get("rho") is not None:
            ci = rank.get("ci")
            ci_text = f", {fmt(100 * rank.get('level', 0.95))} % bootstrap interval " \
                f"{fmt(ci[0])} to {fmt(ci[1])}" if ci else ""
            parts.append(f"- Does the MAE order the walls' slip? Spearman ρ(MAE, v_slip) = "
                         f"**{fmt(rank['rho'])}** over {rank['n']} walls{ci_text} (walls "
                         "resampled).")
        if "n_rmse_within_factor" in s:
            parts.append(f"- Model `{model}` with the predicted slip: RMSE of ln v within "
                         f"{fmt(s.get('rmse_factor_target'))}× the measured-slip RMSE for "
                         f"**{s['n_rmse_within_factor']} of {s['n_walls']}** walls "
                         f"(max ratio {fmt(s.get('rmse_ratio_max'))}, mean RMSE "
                         f"{fmt(s.get('rmse_log_v_loo_mean'))} vs "
                         f"{fmt(s.get('rmse_log_v_ref_mean'))}).")
        return "\n\n".join(parts)


def _given_table(predictor: str | None, model: Mapping[str, Any]) -> str:
    """What each leave-one-wall-out predictor was given (markdown table)."""
    rows = [(f"LOO v_slip (`{predictor}`)", "MAE and v_slip of the other walls; this "
             "wall's MAE")]
    if model:
        name = model.get("name", "–")
        params = ("refitted on the other walls" if model.get("refit")
                  else "fitted on all walls, this one included")
        if model.get("blind"):
            bc = ("outer-wall g = γ̇/μ from the predictor's relation fitted to the other "
                  "walls' outer-wall g against MAE; inner-wall g the other walls' mean; no "
                  "kinematics of this wall")
        else:
            bc = "this wall's measured γ̇/μ at both walls"
        rows.append((f"`{name}`, LOO profile (v_loo)",
                     f"parameters {params}; this wall's μ(r), P(r); the LOO v_slip; {bc}"))
        rows.append((f"`{name}`, reference (v_ref)", f"parameters {params}; this wall's "
                     "μ(r), P(r), measured v_slip and measured γ̇/μ at both walls"))
    table = md_table(["prediction", "given"], rows)
    given = model.get("given") or {}
    walls = [(w, g.get("g_inner_1_s"), g.get("g_outer_1_s")) for w, g in given.items()
             if "g_outer_1_s" in g]
    if walls:
        table += "\n\n" + md_table(["wall", "g inner given (1/s)", "g outer given (1/s)"],
                                     walls)
    together = {w: g["left_out_with"] for w, g in given.items() if g.get("left_out_with")}
    if together:
        table += ("\n\nLeft out together (packings of one outer wall): " + "; ".join(
            f"{w} with {', '.join(o)}" for w, o in together.items()) + ".")
    return table
