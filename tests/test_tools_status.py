"""`status`: the one-shot query of the gateway's status queryable."""

from __future__ import annotations

import io
import json

from dbw_gateway.telemetry import schema
from dbw_gateway.tools import status
from tests import telemetry_support as ts
from tests.telemetry_support import endpoint, tool_args


def run_status(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = status.run(tool_args(status, *argv), out=out, err=err)
    return code, out.getvalue(), err.getvalue()


def test_status_answers_with_counters_and_config_summary(rig):
    rig.drive(6)
    assert rig.wait_published()
    code, out, err = run_status("--connect", endpoint(rig.port))
    assert (code, err) == (0, "")
    assert out.startswith(f"dbw/sim/gateway/status  (schema {schema.SCHEMA_VERSION}, session {rig.publisher.session_id})")
    lines = {line.split()[0]: line.split(None, 1)[1] for line in out.splitlines()[1:] if len(line.split()) > 1}
    assert lines["frames_out"] == "6" and lines["frames_bad"] == "0"
    assert lines["model_id"].startswith("tdnn-")
    assert json.loads(lines["telemetry"])["keys"]["cycle"] == "dbw/sim/gateway/cycle"


def test_status_json_from_the_gateway_config_file(rig):
    code, out, _ = run_status("--config", str(rig.config_path), "--json")
    assert code == 0
    answer = json.loads(out)
    assert answer["key"] == "dbw/sim/gateway/status"
    assert answer["config"]["gateway"]["path"] == str(rig.config_path)
    assert answer["config"]["telemetry"]["multicast_scouting"] is False


def test_status_after_a_gateway_restart_reports_the_new_session(rig):
    rig.restart_publisher()
    code, out, _ = run_status("--connect", endpoint(rig.port), "--json")
    assert code == 0 and json.loads(out)["session"] == rig.publisher.session_id


def test_status_without_a_gateway_fails_clearly():
    port = ts.free_port()
    code, out, err = run_status("--connect", endpoint(port), "--timeout", "0.5")
    assert code == 1 and out == ""
    assert err.strip() == (f"status: no gateway answered on dbw/sim/gateway/status within 0.5 s (connect "
                           f"{endpoint(port)}); is `dbw-gateway run` up with telemetry enabled?")


def test_status_for_another_vehicle_does_not_take_this_gateways_answer(rig):
    code, _, err = run_status("--connect", endpoint(rig.port), "--vehicle", "other", "--timeout", "0.5")
    assert code == 1 and "dbw/other/gateway/status" in err
