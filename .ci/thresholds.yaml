# Thresholds for `granlab check RUN_DIR --thresholds .ci/thresholds.yaml` on the reduced
# CI demo (format: granlab/core/check.py, docs/report.md). Paths point into
# RUN_DIR/report/report.json. Provisional values: to be tuned by the lead on the measured
# reduced demo so that a change that degrades the science fails CI.
report: report/report.json
thresholds:
  # -- slip prediction (issue 8 targets) ---------------------------------------------
  # The reduced demo (granlab analyze --demo --quick) has 3 walls (SI, smooth,
  # leafspring), so the targets are written as fractions: 4 of 6 walls = 0.66.
  - path: summary.slip.n_walls
    min: 3
  - path: summary.slip.fraction_slip_within_factor
    min: 0.66
    note: leave-one-wall-out slip within a factor 1.5 of the measured slip (>= 4 of 6)
  - path: summary.slip.rmse_ratio_of_means
    max: 2.0
    note: mean RMSE(ln v) with predicted slip within 2x the one with measured slip
  - path: summary.slip.fraction_rmse_within_factor
    min: 0.66
    note: per wall, RMSE(ln v) with predicted slip within 2x the measured-slip one
  - path: summary.slip.slip_factor_max
    max: 3.0
    note: no wall's predicted slip off by more than a factor 3
  # -- model fits ----------------------------------------------------------------------
  - path: summary.models.models.nonlocal-kk.rmse_log_v
    max: 0.5
    note: the nonlocal model fits all walls with one parameter set
  - path: summary.models.models.nonlocal-kk.chi2_red
    max: 20
  - path: summary.models.models.nonlocal-kk.mu_s
    min: 0.1
    max: 0.8
    optional: true
    note: recovered mu_s (set to truth +- tolerance once the twin truth is fixed)
  - path: summary.models.models.nonlocal-kk.A
    min: 0.05
    max: 5.0
    optional: true
  - path: summary.models.models.nonlocal-kk.b
    min: 0.05
    max: 10.0
    optional: true
  - path: summary.models.best_model_aic
    equals: nonlocal-kk
    optional: true
    note: the twin is built on the nonlocal model, so it should win on AIC
  # -- measured fields -----------------------------------------------------------------
  - path: summary.fluctuations.mae.*
    min: 0.0
    note: every wall has an MAE
  - path: summary.kinematics.v_slip_m_s.*
    min: 0.0
