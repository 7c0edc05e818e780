"""The telemetry docs match the wire: JSON Schemas in docs/schemas, checked against a real `run`.

The payloads are collected by docs/examples/subscribe.py, the plain-Zenoh example
subscriber of the docs (it imports nothing of puncture-rt), while a real `run` of the
paper's ARETDIC faults on the simulated rig: so the test sees samples, status, events,
the info reply, the fault status and the terminal status.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from _hang import HANG_S
from _net import free_port
from puncture_rt.config.loading import resolve
from puncture_rt.service.realtime import run
from puncture_rt.recording.reader import read_recording
from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.telemetry import schemas
from puncture_rt.telemetry.session import loopback_overrides
from puncture_rt.telemetry.status import LiveStatus

jsonschema = pytest.importorskip("jsonschema")

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "docs" / "examples" / "subscribe.py"


@pytest.mark.parametrize("name", sorted(schemas.ALL))
def test_docs_schemas_are_current(name: str) -> None:
    path = REPO / "docs" / "schemas" / name
    assert path.read_text(encoding="utf-8") == schemas.text(schemas.ALL[name]), (
        f"{path} is stale: puncture-rt config schema --out docs/schemas")
    jsonschema.Draft202012Validator.check_schema(schemas.ALL[name])


def test_docs_schemas_are_exactly_the_generated_set() -> None:
    on_disk = {p.name for p in (REPO / "docs" / "schemas").glob("*.json")}
    assert on_disk == set(schemas.ALL), "docs/schemas/ holds a file no model generates, or misses one"


def test_config_schema_out_writes_the_generated_documents(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from puncture_rt.cli.main import app

    stale = tmp_path / "status.schema.json"
    stale.write_text("{}\n", encoding="utf-8")  # a drifted file is replaced, not kept
    res = CliRunner().invoke(app, ["config", "schema", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    for name, doc in schemas.ALL.items():
        assert (tmp_path / name).read_text(encoding="utf-8") == schemas.text(doc)
    res = CliRunner().invoke(app, ["config", "schema", "--kind", "event"])
    assert res.exit_code == 0 and json.loads(res.output) == schemas.EVENT_SCHEMA


def test_a_drifted_model_changes_its_document() -> None:
    """The drift test can fail: a model field renamed gives another document."""
    from pydantic import create_model

    drifted = create_model("Drops", __base__=schemas.wire.Drops, ring_lost=(int, 0))
    saved = schemas.MODELS["status"]
    try:
        schemas.MODELS["status"] = drifted
        assert schemas.text(schemas.schema_of("status")) != schemas.text(schemas.STATUS_SCHEMA)
    finally:
        schemas.MODELS["status"] = saved


@pytest.mark.parametrize("payload", [
    {"kind": "transition", "seq": -1}, {"cmd": "stop", "extra": 1}, {"v": 2},
], ids=["negative-seq", "unknown-command-field", "header-version"])
def test_schemas_refuse_what_the_models_refuse(payload: dict[str, Any]) -> None:
    doc = {"kind": schemas.EVENT_SCHEMA, "cmd": schemas.COMMAND_SCHEMA, "v": schemas.SAMPLES_HEADER_SCHEMA}[
        next(iter(payload))]
    base = {"rig": "r", "wall_time_s": 1.0, "event_seq": 1} if "kind" in payload else {}
    assert not _validator(doc).is_valid({**base, **payload})


def test_sample_dicts_leave_out_the_padding_byte() -> None:
    from puncture_rt.core.sample import HIDDEN_FIELDS
    from puncture_rt.telemetry.payloads import records_to_dicts

    r = np.zeros(3, dtype=SAMPLE_DTYPE)
    r["seq"] = [1, 2, 2**64 - 1]
    rows = records_to_dicts(r, ["a"])
    assert rows and not HIDDEN_FIELDS & set(rows[0]) and rows[2]["seq"] == 2**64 - 1 and rows[0]["phase_name"] == "a"


def _validator(schema: dict[str, Any]) -> Any:
    return jsonschema.Draft202012Validator(schema)


def test_live_status_counts_missed_deadlines_and_keeps_the_fault() -> None:
    r = np.zeros(10, dtype=SAMPLE_DTYPE)
    r["seq"] = np.arange(10)
    deadline_k = np.array([0, 1, 2, 5, 6, 7, 8, 9, 12, 13])  # 2 + 2 deadlines skipped
    r["lateness_ns"] = 1_000
    r["t_ns"] = deadline_k * 100_000 + r["lateness_ns"]
    r["state"] = 2
    r["f_un"], r["f_ref_un"] = 3.0, 1.0
    live = LiveStatus(["track"], controller="tdic", rate_hz=10_000.0)
    live.add(r[:4])
    live.add(r[4:])
    assert live.event({"kind": "fault", "t_ns": 5, "seq": 9, "detail": {"check": "force_limit", "value": 2.0,
                                                                      "limit": 1.0}})
    st = live.build(state=5, drops_ring=3)
    _validator(schemas.STATUS_SCHEMA).validate({"rig": "r", "wall_time_s": 1.0, **st})
    schemas.wire.Status.model_validate({"rig": "r", "wall_time_s": 1.0, **st})
    assert st["loop"]["missed_deadlines"] == 4 and st["drops"]["ring"] == 3
    assert st["force"]["error_un"] == 2.0 and st["rmse"]["force_un"] == 2.0
    assert st["fault"]["check"] == "force_limit" and st["state"] == "fault"
    assert not live.event({"kind": "phase_end", "t_ns": 6, "seq": 9, "detail": {}})


def test_example_subscriber_sees_schema_valid_payloads_of_a_faulting_run(tmp_path: Path) -> None:
    port = free_port()
    proc = subprocess.Popen([sys.executable, str(EXAMPLE), "--listen", f"tcp/127.0.0.1:{port}", "--json",
                             "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    got: list[dict[str, Any]] = []
    ready = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            msg = json.loads(line)
            msg["t_arrival"] = time.time()
            got.append(msg)
            if msg["type"] == "ready":
                ready.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert ready.wait(HANG_S), "the example subscriber did not start"
        # status every 5 s only, so a fault status within 1 s of the fault can only be the immediate one
        # the paper's ARETDIC on the stiff stage limit-cycles into a fault (the default rig runs it through)
        cfg = resolve(None, rig_path=Path(__file__).resolve().parents[1] / "hal" / "sim-stiff.toml",
                      overrides=["telemetry.enabled=true", "telemetry.status_hz=0.2"])
        out = tmp_path / "fault.mcap"
        summary = run(cfg, duration_s=3.0, out_path=out, rt=False, arm_s=1.0, install_signals=False,
                      zenoh_overrides=loopback_overrides(connect=[port], timeout_ms=5000))
        deadline = time.monotonic() + HANG_S
        while time.monotonic() < deadline and not any(
                m["type"] == "status" and m["payload"]["final"] for m in list(got)):
            time.sleep(0.1)
        time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGINT)  # as Ctrl-C: the example prints its loss count, then exits
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    reader.join(HANG_S)
    assert summary["telemetry"]["ok"] is True, summary["telemetry"]
    assert summary["final_state"] == "fault", "ARETDIC with the paper's gains was expected to fault"
    by_type: dict[str, list[dict[str, Any]]] = {}
    for m in got:
        by_type.setdefault(m["type"], []).append(m)
    assert {"samples", "status", "event", "info", "lost"} <= set(by_type), {k: len(v) for k, v in by_type.items()}
    assert by_type["lost"][-1]["payload"] == {"gap": 0, "before_first": 0, "zenoh_missed": 0}
    assert by_type["samples"][0]["payload"]["header"]["first_seq"] == 0
    info = by_type["info"][0]["payload"]
    assert info["zid"] and isinstance(info["endpoints"], list) and "status" in info
    for kind, schema in (("status", schemas.STATUS_SCHEMA), ("event", schemas.EVENT_SCHEMA),
                         ("info", schemas.INFO_SCHEMA)):
        v = _validator(schema)
        for m in by_type[kind]:
            v.validate(m["payload"])
            schemas.MODELS[kind].model_validate(m["payload"])  # the models themselves take the wire
    hv = _validator(schemas.SAMPLES_HEADER_SCHEMA)
    for m in by_type["samples"]:
        hv.validate(m["payload"]["header"])
        schemas.wire.SamplesHeader.model_validate(m["payload"]["header"])
    statuses = [m["payload"] for m in by_type["status"]]
    assert all(s["controller"] == "aretdic" and s["source"] == "run" for s in statuses)
    final = statuses[-1]
    assert final["final"] and final["state"] == "fault" and final["fault"] is not None
    assert sum(s["final"] for s in statuses) == 1
    rec = read_recording(out)
    assert final["samples"] == len(rec.samples) and final["seq"] == int(rec.samples["seq"][-1])
    assert final["drops"]["ring"] == 0
    # missed deadlines, counted from the samples' deadlines, agree with the loop's own count
    assert final["loop"]["missed_deadlines"] == summary["timing"]["missed_periods"]
    # the fault went out at once, not at the next 5 s status slot
    fault_ev = next(m for m in by_type["event"] if m["payload"]["kind"] == "fault")
    first = next(m for m in by_type["status"] if m["payload"]["fault"] is not None)
    # not by the wall clock (a loaded host stretches it): the first status naming the fault is sent
    # before the loop ran one status period (5 s) of ticks on. It is an extra status, or, when the
    # I/O process drains the fault and the run's end in one cycle (seen at load 15), the final one
    ticks_per_status = 10_000 / 0.2
    assert 0 <= first["payload"]["seq"] - fault_ev["payload"]["seq"] < ticks_per_status
    assert fault_ev["payload"]["check"]  # flat: the detail's fields sit beside kind
    assert first["payload"]["fault"]["check"] == fault_ev["payload"]["check"]
