"""The unit rule of record keys (labframe.records.check_record_units) on hand-made records."""

from __future__ import annotations

import pytest

from labframe.records import DIMENSIONLESS_KEYS, check_record_units


@pytest.mark.parametrize(
    "key",
    ["radius_um", "lag_s", "G_storage_Pa", "moment_Am2", "velocity_um_per_s", "viscosity_Pa_s",
     "msd_um2", "Ms_Am2_per_kg", "density_kg_per_m3", "omega_rad_s", "memory_frames", "n_tracks",
     "moment_spread_rel", *DIMENSIONLESS_KEYS],
)  # fmt: skip
def test_a_number_under_a_key_with_a_unit_or_a_dimensionless_key_passes(key):
    assert check_record_units({"results": {key: 1.5, f"{key}_list": None}}) == []


@pytest.mark.parametrize("key", ["plateau", "G0", "t", "radius", "msd_um2x", "value", "um"])
def test_a_number_under_a_key_without_a_unit_is_reported_with_its_path(key):
    assert check_record_units({"results": {key: 2.0}}) == [f"results.{key}"]


def test_lists_components_quantities_and_references():
    rec = {
        "G0": {"value": 600.0, "stderr": 30.0, "unit": "Pa"},  # rule 2
        "details": {
            "ci95": {"G0": [540.0, 700.0]},  # rule 3: G0 is a quantity of this record
            "drift_px": {"x": 0.1, "y": -0.2},  # rule 1 through the enclosing key
            "lag_frames": [1, 2, 4],  # a list takes its key
            "flags": [True, False, None],  # booleans and null are not numbers
        },
    }
    assert check_record_units(rec) == []
    rec["details"]["ci95"]["c_star"] = [2.73, 2.74]  # no quantity c_star in this record
    assert check_record_units(rec) == ["details.ci95.c_star[0]", "details.ci95.c_star[1]"]


def test_a_quantity_needs_a_unit_string():
    assert check_record_units({"G0": {"value": 1.0, "stderr": 0.1, "unit": None}}) == [
        "G0.value",
        "G0.stderr",
    ]


def test_matrices_are_covered_only_when_every_parameter_is_named_with_its_unit():
    ok = {"covariance": {"parameters": ["Ms_Am2_per_kg", "ln_G0"], "matrix": [[1.0, 0], [0, 1]]}}
    assert check_record_units(ok) == []
    curve = {"covariance": [[1.0]], "parameter_order": ["a_m_per_A"]}
    assert check_record_units(curve) == []
    bad = {"covariance": {"parameters": ["Ms", "ln_G0"], "matrix": [[1.0]]}}
    assert check_record_units(bad) == ["covariance.matrix[0][0]"]
