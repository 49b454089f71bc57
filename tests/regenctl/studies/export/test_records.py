"""MDF4 and MCAP records of a run: read back by asammdf's and the mcap library's own readers equal
to the CSV, the CAN trace attached, ``regenctl analyze`` the same from all three, bad files refused
with one clear message."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import can
import numpy as np
import pytest
from asammdf import MDF
from mcap.reader import make_reader

from regenctl.runtime import app
from regenctl.runtime.config import parse_config
from regenctl.runtime.records.messages import ROW_SCHEMA_NAME, TOPIC_ROW, row_json_schema
from regenctl.runtime.telemetry.reader import TelemetryFileError, read_telemetry
from regenctl.runtime.telemetry.schema import COLUMNS, FAULT_NAMES, UNITS
from regenctl.studies.evaluation.analysis import analyze_telemetry
from regenctl.studies.export import export_record, read_record

# asammdf's MDF4.__del__ raises AttributeError for an object whose __init__ failed (the damaged
# files read here); it is reported at garbage collection, not by the test that made it.
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

#: A simulated run with a NaN current (aux_channel, 2 s) and a deflection dropout
#: (unhealthy_sample): NaN cells, fault codes and health bits in the record.
FAULTY = {
    "hal": {
        "sim": {
            "seed": 3,
            "excitation": {"kind": "random"},
            "faults": {
                "current": {"mode": "nan", "start_s": 4.0, "duration_s": 2.0},
                "deflection": {
                    "mode": "dropout",
                    "start_s": 12.0,
                    "duration_s": 1.0,
                    "dropout_rate": 0.5,
                },
            },
        }
    }
}


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """The CSV of a 25 s simulated run with faults, and a CAN trace beside it."""
    d = tmp_path_factory.mktemp("run")
    csv = d / "run.csv"
    app.simulate(parse_config(FAULTY), duration_s=25.0, telemetry_path=str(csv))
    with can.Logger(str(d / "run.asc")) as trace:
        for i in range(20):
            trace.on_message_received(
                can.Message(timestamp=1.7e9 + i * 0.01, arbitration_id=0x110, data=bytes([i] * 8))
            )
    return csv


@pytest.fixture(scope="module")
def records(run: Path, tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("records")
    trace = run.with_suffix(".asc")
    return {
        fmt: export_record(run, fmt, d / f"run.{fmt}", can_trace=trace) for fmt in ("mf4", "mcap")
    }


def test_the_run_has_nan_cells_and_fault_codes_to_carry(run: Path):
    data = read_telemetry(run)
    assert np.isnan(data["current_a"]).sum() >= 150
    assert {2, 7} <= set(np.unique(data["fault"]).astype(int))
    assert np.count_nonzero(data["health"]) > 0


def test_asammdf_reads_every_value_of_the_run_equal_to_the_csv_with_units(run, records):
    ref = read_telemetry(run)
    with MDF(records["mf4"]) as mdf:
        for c in COLUMNS:
            sig = mdf.get(c, raw=True)
            assert np.array_equal(sig.samples.astype(float), ref[c], equal_nan=True), c
            assert sig.unit == UNITS[c], c
            assert np.allclose(sig.timestamps, ref["t_s"] - ref["t_s"][0], rtol=0, atol=1e-9)
        # the codes as names: asammdf applies the value tables
        fault = mdf.get("fault").samples
        names = {0: "none", **FAULT_NAMES}
        assert [x.decode() for x in fault] == [names[int(k)] for k in ref["fault"]]
        health = mdf.get("health").samples
        bad = np.flatnonzero(ref["health"])[0]
        assert b"deflection" in health[bad] or b"current" in health[bad]
        assert health[np.flatnonzero(ref["health"] == 0)[0]] == b""


def test_the_mcap_library_reads_every_row_equal_to_the_csv_with_the_live_views_schema(run, records):
    ref = read_telemetry(run)
    got: dict[str, list[float]] = {c: [] for c in COLUMNS}
    with open(records["mcap"], "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=[TOPIC_ROW]):
            assert schema.name == ROW_SCHEMA_NAME and schema.encoding == "jsonschema"
            assert json.loads(schema.data) == row_json_schema()
            assert channel.message_encoding == "json"
            msg = json.loads(message.data)
            for c in COLUMNS:  # a column left out is NaN (this run has no infinities)
                got[c].append(np.nan if msg.get(c) is None else msg[c])
    for c in COLUMNS:
        assert np.array_equal(np.array(got[c], dtype=float), ref[c], equal_nan=True), c


def test_the_can_trace_is_attached_to_both_byte_for_byte(run, records):
    trace = run.with_suffix(".asc").read_bytes()
    with MDF(records["mf4"]) as mdf:
        data, name, _md5 = mdf.extract_attachment(0)
        assert bytes(data) == trace and Path(name).name == "run.asc"
    with open(records["mcap"], "rb") as f:
        (att,) = list(make_reader(f).iter_attachments())
        assert att.data == trace and att.name == "run.asc"


def test_analyze_gives_the_same_figures_from_csv_mf4_and_mcap(run, records):
    reports = [analyze_telemetry(p) for p in (run, records["mf4"], records["mcap"])]
    for r in reports:
        r.pop("source")
    assert reports[0] == reports[1] == reports[2]
    assert reports[0]["faults"]


def test_read_record_equals_the_csv_for_every_format(run, records):
    ref = read_telemetry(run)
    for path in records.values():
        data = read_record(path)
        for c in COLUMNS:
            assert np.array_equal(data[c], ref[c], equal_nan=True), (path, c)


def test_a_record_converts_again_and_stays_equal(run, records, tmp_path):
    again = export_record(records["mcap"], "mf4", tmp_path / "again.mf4")
    ref = read_telemetry(run)
    data = read_record(again)
    assert all(np.array_equal(data[c], ref[c], equal_nan=True) for c in COLUMNS)


# --- bad inputs -----------------------------------------------------------------------------
def _cut(src: Path, dst: Path, fraction: float) -> Path:
    raw = src.read_bytes()
    dst.write_bytes(raw[: int(len(raw) * fraction)])
    return dst


@pytest.mark.parametrize("fraction", [0.5, 0.98])
@pytest.mark.parametrize("fmt", ["mf4", "mcap"])
def test_a_truncated_record_is_one_clear_error(records, tmp_path, fmt, fraction):
    bad = _cut(records[fmt], tmp_path / f"cut.{fmt}", fraction)
    with pytest.raises(TelemetryFileError) as err:
        read_record(bad)
    text = str(err.value)
    assert text.startswith(f"{bad}: ") and "\n" not in text


def test_a_file_of_another_kind_named_mf4_or_mcap_is_refused_by_what_it_is(run, records, tmp_path):
    csv_as_mf4 = shutil.copy(run, tmp_path / "run.mf4")
    with pytest.raises(TelemetryFileError, match=r"not an ASAM MDF file \(named \.mf4"):
        read_record(csv_as_mf4)
    mcap_as_mf4 = shutil.copy(records["mcap"], tmp_path / "x.mf4")
    with pytest.raises(TelemetryFileError, match="MCAP file"):
        read_record(mcap_as_mf4)
    mf4_as_mcap = shutil.copy(records["mf4"], tmp_path / "x.mcap")
    with pytest.raises(TelemetryFileError, match="not an MCAP file"):
        read_record(mf4_as_mcap)
    mf4_as_csv = shutil.copy(records["mf4"], tmp_path / "x.csv")
    with pytest.raises(TelemetryFileError, match=r"named \.csv, but it is an ASAM MDF file"):
        read_record(mf4_as_csv)


def test_an_mdf_of_other_signals_is_not_a_telemetry_record(tmp_path):
    from asammdf import Signal

    other = tmp_path / "other.mf4"
    with MDF(version="4.10") as mdf:
        mdf.append([Signal(np.arange(5.0), np.arange(5.0), name="engine_speed", unit="rpm")])
        mdf.save(other, overwrite=True)
    with pytest.raises(TelemetryFileError, match="missing channels: t_s, cycle, h_m"):
        read_record(other)


def test_an_mcap_of_other_topics_or_with_a_bad_row_is_refused(tmp_path):
    from mcap.writer import Writer

    def write(path: Path, topic: str, payloads: list[bytes]) -> Path:
        with open(path, "wb") as f:
            w = Writer(f)
            w.start()
            ch = w.register_channel(topic=topic, message_encoding="json", schema_id=0)
            for i, p in enumerate(payloads):
                w.add_message(ch, i + 1, p, i + 1)
            w.finish()
        return path

    with pytest.raises(TelemetryFileError, match=f"no {TOPIC_ROW} topic"):
        read_record(write(tmp_path / "a.mcap", "/other", [b"{}"]))
    with pytest.raises(TelemetryFileError, match="row 1: not a telemetry row: no 't_s'"):
        read_record(write(tmp_path / "b.mcap", TOPIC_ROW, [b'{"x": 1}']))
    with pytest.raises(TelemetryFileError, match="row 1: not a telemetry row"):
        read_record(write(tmp_path / "c.mcap", TOPIC_ROW, [b"not json"]))


def test_a_record_whose_values_break_the_schema_gets_the_csv_checks_by_row(tmp_path, run):
    """The MDF4/MCAP readers hand their columns to the CSV's checks (time backwards here)."""
    from regenctl.studies.export.mcap_file import write_mcap

    data = read_telemetry(run)
    data["t_s"] = data["t_s"].copy()
    data["t_s"][5] = data["t_s"][3]
    meta = {"start_time_utc": "2026-01-01T00:00:00+00:00"}
    write_mcap(data, tmp_path / "back.mcap", meta)
    with pytest.raises(TelemetryFileError, match="row 6: t_s does not increase"):
        read_record(tmp_path / "back.mcap")


def test_export_refuses_a_wrong_suffix_a_bad_trace_and_its_own_source(run, tmp_path):
    with pytest.raises(TelemetryFileError, match=r"name ends in \.mcap"):
        export_record(run, "mcap", tmp_path / "x.json")
    bad_trace = tmp_path / "t.asc"
    bad_trace.write_text("")
    with pytest.raises(TelemetryFileError, match=r"t\.asc: the CAN trace has no frames"):
        export_record(run, "mcap", tmp_path / "x.mcap", can_trace=bad_trace)
    with pytest.raises(TelemetryFileError, match="not a CAN trace"):
        export_record(run, "mcap", tmp_path / "x.mcap", can_trace=run)
    assert not list(tmp_path.glob("*.mcap")) and not list(tmp_path.glob(".*tmp*"))
