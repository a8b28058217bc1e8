"""The published JSON Schemas of the records: valid draft 2020-12, shipped as package data,
enforced on write (a bug: RecordSchemaError) and on read (InputError naming file and key)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import jsonschema
import pytest

from labframe.errors import InputError
from labframe.jsonschemas import (
    RECORD_SCHEMA,
    RecordSchemaError,
    error_path,
    load_schema,
    validate_read,
    validate_written,
)
from labframe.records import build_record, read_record, write_record

ROOT = Path(__file__).resolve().parents[2]
SCHEMAS = [
    ("labframe", "record.schema.json", "softgel-toolkit/record/1"),
    ("microrheo", "gser_summary.schema.json", "softgel-toolkit/microrheo-gser-summary/1"),
    ("calib", "result.schema.json", "softgel-toolkit/calib-result/1"),
    ("calib", "parameters.schema.json", "softgel-toolkit/parameters/1"),
    ("calib", "magnet_arrangement.schema.json", "softgel-toolkit/magnet-arrangement/1"),
]


@pytest.mark.parametrize(("package", "filename", "sid"), SCHEMAS)
def test_each_schema_is_valid_2020_12_versioned_and_package_data(package, filename, sid):
    schema = load_schema(package, filename)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$id"] == sid
    assert sid.rsplit("/", 1)[-1].isdigit()  # versioned
    assert schema["properties"]["schema"] == {"const": sid}
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ][package]
    assert "schemas/*.json" in globs


def test_write_record_writes_the_schema_id_and_a_valid_record(tmp_path):
    (tmp_path / "in.csv").write_text("a\n1\n")
    p = write_record(tmp_path, "calib demo", inputs={"input": tmp_path / "in.csv"},
                     parameters={"radius_um": 0.5}, results={"G0": {"value": 1.0, "stderr": 0.1,
                     "unit": "Pa"}}, warnings_list=["w"])  # fmt: skip
    rec = json.loads(p.read_text())
    assert rec["schema"] == RECORD_SCHEMA
    jsonschema.Draft202012Validator(load_schema("labframe", "record.schema.json")).validate(rec)
    assert read_record(tmp_path) == rec


def test_a_record_that_breaks_its_schema_is_not_written(tmp_path):
    # a quantity with a negative standard error: the caller computed nonsense (a bug)
    with pytest.raises(RecordSchemaError, match=r"results\.G0\.stderr"):
        write_record(tmp_path, "calib demo",
                     results={"G0": {"value": 1.0, "stderr": -0.1, "unit": "Pa"}})  # fmt: skip
    with pytest.raises(RecordSchemaError, match="command"):
        write_record(tmp_path, "")
    assert not (tmp_path / "record.json").exists()


@pytest.mark.parametrize(
    ("mutate", "key"),
    [
        (lambda r: r.pop("software"), "software"),
        (lambda r: r.update(date="yesterday"), "date"),
        (lambda r: r["inputs"]["input"].update(sha256="xyz"), "inputs.input.sha256"),
        (lambda r: r["inputs"]["input"].update(size_bytes=3), "inputs.input.size_bytes"),
        (lambda r: r.update(warnings="none"), "warnings"),
        (lambda r: r["results"].update(G0={"value": "1", "unit": "Pa"}), "results.G0.value"),
    ],
)
def test_a_broken_record_read_back_names_file_and_key(tmp_path, mutate, key):
    (tmp_path / "in.csv").write_text("a\n1\n")
    rec = build_record("calib demo", inputs={"input": tmp_path / "in.csv"})
    mutate(rec)
    p = tmp_path / "record.json"
    p.write_text(json.dumps(rec))
    with pytest.raises(InputError) as exc:
        read_record(p)
    assert exc.value.key == key
    assert exc.value.file == str(p)


def test_an_unknown_schema_version_is_refused_and_a_legacy_record_is_read(tmp_path):
    rec = build_record("microrheo msd", parameters={"dims": 2})
    (tmp_path / "record.json").write_text(json.dumps({**rec, "schema": "softgel-toolkit/record/9"}))
    with pytest.raises(InputError, match="not a version this toolkit reads") as exc:
        read_record(tmp_path)
    assert exc.value.key == "schema"
    legacy = {k: v for k, v in rec.items() if k != "schema"}  # written before the schemas
    (tmp_path / "record.json").write_text(json.dumps(legacy))
    assert read_record(tmp_path)["command"] == "microrheo msd"


def test_gser_reading_a_broken_msd_record_is_an_input_error(tmp_path, capsys):
    from microrheo.cli import main

    (tmp_path / "msd.csv").write_text("lag_s,msd_um2\n0.1,0.01\n0.2,0.02\n")
    rec = build_record("microrheo msd", parameters={"dims": 2})
    rec["warnings"] = [3]
    (tmp_path / "record.json").write_text(json.dumps(rec))
    rc = main(["gser", str(tmp_path / "msd.csv"), "-o", str(tmp_path / "g"), "--dims", "2",
               "--bead-radius-um", "0.5", "--temperature-K", "295", "--method", "mason"])  # fmt: skip
    assert rc == 2
    assert "record.json: 'warnings[0]'" in capsys.readouterr().err
    assert not (tmp_path / "g").exists()


def test_error_paths_name_list_items_and_missing_keys():
    schema = {"type": "object", "required": ["a"], "properties": {"b": {"type": "array",
              "items": {"type": "integer"}}}}  # fmt: skip
    v = jsonschema.Draft202012Validator(schema)
    (missing,) = v.iter_errors({})
    assert error_path(missing) == "a"
    (item,) = v.iter_errors({"a": 1, "b": [1, "x"]})
    assert error_path(item) == "b[1]"


def test_summary_and_result_writers_validate_and_readers_refuse(tmp_path):
    from calib._io import read_result, write_result
    from microrheo.pipeline import read_summary, write_summary

    summary = {"method": "mason", "dims": 2, "bead_radius_um": 0.5, "temperature_K": 295.0,
               "plateau_G_storage_Pa": 1.2, "plateau_G_storage_stderr_Pa": 0.1,
               "plateau_omega_range_rad_s": [1.0, 10.0], "viscosity_Pa_s": None,
               "viscosity_stderr_Pa_s": None, "viscosity_from_G_loss_Pa_s": None,
               "viscosity_lag_range_s": None, "bands": True, "band_level": 0.95,
               "n_bootstrap": 50, "warnings": []}  # fmt: skip
    write_summary(tmp_path / "summary.json", summary)
    assert read_summary(tmp_path)["schema"] == "softgel-toolkit/microrheo-gser-summary/1"
    with pytest.raises(RecordSchemaError, match="dims"):
        write_summary(tmp_path / "s2.json", {**summary, "dims": 4})
    bad = json.loads((tmp_path / "summary.json").read_text())
    bad["plateau_G_storage_Pa"] = -1.0
    (tmp_path / "summary.json").write_text(json.dumps(bad))
    with pytest.raises(InputError) as exc:
        read_summary(tmp_path)
    assert exc.value.key == "plateau_G_storage_Pa"

    result = {"step": "calib demo", "G0": {"value": 600.0, "stderr": 40.0, "unit": "Pa"},
              "warnings": [], "figures": ["g.png"], "details": {}}  # fmt: skip
    write_result(tmp_path / "result.json", result)
    assert read_result(tmp_path)["schema"] == "softgel-toolkit/calib-result/1"
    with pytest.raises(RecordSchemaError, match="figures"):
        write_result(tmp_path / "r2.json", {**result, "figures": ["../g.png"]})
    bad = json.loads((tmp_path / "result.json").read_text())
    bad["G0"]["unit"] = None
    (tmp_path / "result.json").write_text(json.dumps(bad))
    with pytest.raises(InputError) as exc:
        read_result(tmp_path)
    assert exc.value.key == "G0.unit"


def test_validate_helpers_on_a_plain_dict():
    validate_written(build_record("x"), "labframe", "record.schema.json")
    with pytest.raises(InputError):
        validate_read([], "labframe", "record.schema.json")
