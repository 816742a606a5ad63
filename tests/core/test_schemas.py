"""Table schemas: missing columns, dtypes, NaN/inf are DataErrors naming stage/table/column."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from granlab.core.errors import DataError
from granlab.core.schemas import SCHEMAS, validate_table


def _velocity(n=4):
    r = np.linspace(0.16, 0.27, n)
    return pd.DataFrame({"dr": r - 0.15, "r": r, "v_theta": 1e-3, "v_sem": 1e-4, "dv2": 1e-7,
                         "gamma_dot": 0.1, "gamma_dot_sem": 0.01, "n": [3, 4, 5, 6][:n]})


def test_the_tables_of_the_design_exist():
    assert {"particles", "trajectories", "velocity_profile", "contacts", "stress_profile",
            "fluctuation_profile", "rheology_measured"} <= set(SCHEMAS)
    for schema in SCHEMAS.values():
        assert all(c.unit is not None and c.description for c in schema.columns)
        assert schema.empty().columns.tolist() == [c.name for c in schema.columns
                                                   if c.required]


def test_valid_table_is_coerced():
    df = _velocity()
    df["n"] = df["n"].astype(float)
    out = validate_table(df, "velocity_profile", stage="kinematics")
    assert out["n"].dtype == np.int64 and out["r"].dtype == np.float64


def test_missing_column_names_stage_table_column():
    df = _velocity().drop(columns=["v_sem"])
    with pytest.raises(DataError) as info:
        validate_table(df, "velocity_profile", stage="kinematics", plugin="p")
    e = info.value
    assert (e.stage, e.table, e.column, e.plugin) == ("kinematics", "velocity_profile",
                                                      "v_sem", "p")


def test_nan_where_not_allowed_and_allowed():
    df = _velocity()
    df.loc[2, "r"] = np.nan
    with pytest.raises(DataError, match="'r' of table 'velocity_profile' holds NaN"):
        validate_table(df, "velocity_profile", stage="kinematics")
    df = _velocity()
    df.loc[1, "v_theta"] = np.nan  # a bin without samples
    assert np.isnan(validate_table(df, "velocity_profile")["v_theta"][1])
    df = _velocity()
    df.loc[0, "dr"] = np.inf
    with pytest.raises(DataError, match="NaN or infinity"):
        validate_table(df, "velocity_profile")


def test_wrong_dtypes():
    df = _velocity()
    df["n"] = [1.0, 2.5, 3.0, 4.0]
    with pytest.raises(DataError, match="must hold integers"):
        validate_table(df, "velocity_profile")
    df = _velocity()
    df["r"] = ["a", "b", "c", "d"]
    with pytest.raises(DataError, match="cannot be read as float") as info:
        validate_table(df, "velocity_profile", stage="s")
    assert info.value.column == "r"
    with pytest.raises(DataError, match="expected a DataFrame"):
        validate_table({"r": [1]}, "velocity_profile")
