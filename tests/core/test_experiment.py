"""The experiment model: validation errors name the field; paths stay in the directory."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from granlab.core.errors import ConfigError
from granlab.core.experiment import load_experiment, save_experiment

BASE = {
    "name": "x",
    "geometry": {"kind": "annulus", "inner_radius_m": 0.15, "outer_radius_m": 0.28,
                 "centre_px": [100.0, 200.0], "inner_wall": "inner-SI", "outer_wall": "SO"},
    "particles": {"diameters_m": [0.009, 0.011], "fractions": [0.5, 0.5],
                  "density_kg_m3": 1000.0, "thickness_m": 0.005},
    "optics": {"pixel_size_m": 0.001},
    "timing": {"frame_interval_s": 0.5},
    "drive": {"inner_wall_speed_m_s": 0.01, "sense": "cw"},
}


def _write(tmp_path, data):
    (tmp_path / "experiment.yaml").write_text(yaml.safe_dump(data))
    return tmp_path


def test_load_and_derived_quantities(tmp_path):
    exp = load_experiment(_write(tmp_path, BASE))
    assert exp.directory == tmp_path.resolve()
    assert exp.mean_diameter_m == pytest.approx(0.010)
    assert exp.particles.areal_density_kg_m2 == pytest.approx(5.0)
    assert exp.drive_sign == -1.0
    # pixel (col, row) -> cell: x right, y up, origin at the centre
    x, y, r, th = exp.cell_coordinates(np.array([110.0, 100.0]), np.array([200.0, 190.0]))
    np.testing.assert_allclose(x, [0.01, 0.0])
    np.testing.assert_allclose(y, [0.0, 0.01])
    np.testing.assert_allclose(th, [0.0, np.pi / 2])


def test_round_trip(tmp_path):
    exp = load_experiment(_write(tmp_path, BASE))
    save_experiment(exp, tmp_path / "copy")
    again = load_experiment(tmp_path / "copy")
    assert again.model_dump() == exp.model_dump()


@pytest.mark.parametrize("patch, field", [
    ({"optics": {"pixel_size_m": -1}}, "optics.pixel_size_m"),
    ({"timing": {"frame_interval_s": 0.1, "fps": 3}}, "timing.fps"),
    ({"geometry": {**BASE["geometry"], "outer_radius_m": 0.1}}, "geometry"),
])
def test_errors_name_the_field(tmp_path, patch, field):
    with pytest.raises(ConfigError) as info:
        load_experiment(_write(tmp_path, {**BASE, **patch}))
    assert info.value.field.startswith(field)
    assert info.value.path.endswith("experiment.yaml")


def test_unsafe_yaml_and_escaping_paths(tmp_path):
    (tmp_path / "experiment.yaml").write_text("!!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigError, match="cannot parse YAML"):
        load_experiment(tmp_path)
    exp = load_experiment(_write(tmp_path, BASE))
    with pytest.raises(ConfigError, match="leaves the experiment directory"):
        exp.resolve("../elsewhere")
    with pytest.raises(ConfigError, match="no experiment.yaml"):
        load_experiment(tmp_path / "missing")


def test_centre_fit_must_be_resolved(tmp_path):
    data = {**BASE, "geometry": {**BASE["geometry"], "centre_px": "fit"}}
    exp = load_experiment(_write(tmp_path, data))
    with pytest.raises(ConfigError, match="centre"):
        exp.centre_px()
    assert exp.with_centre((1.0, 2.0)).centre_px() == (1.0, 2.0)
