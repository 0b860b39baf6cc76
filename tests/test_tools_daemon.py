"""The tools against the real daemon process (`dbw-gateway run`) over python-can-remote buses,
including a daemon restart on the same telemetry port while `record` keeps running."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from contextlib import ExitStack, closing
from pathlib import Path

import pytest

from tests.support_daemon import Drive, NotifyListener, gateway_config, run_daemon, wait_until
from tests.telemetry_support import REPO, free_port


def jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.endswith("}")]


@pytest.mark.slow
def test_status_and_record_against_the_daemon_survive_its_restart(tmp_path: Path, servers) -> None:
    planner, vehicle = servers
    config = gateway_config(tmp_path, planner, vehicle, telemetry_port=free_port())
    out = tmp_path / "run.jsonl"
    recorder = None
    # the daemon runs twice, each with its own listener as systemd; the drive goes on across the restart
    with ExitStack() as stack:
        notify = stack.enter_context(closing(NotifyListener()))
        daemon = stack.enter_context(run_daemon(config, tmp_path / "gw1.log", notify=notify))
        drive = stack.enter_context(closing(Drive(planner, vehicle)))
        try:
            drive.wait_for_scmd(12.0)

            status = subprocess.run([sys.executable, "-m", "dbw_gateway.tools.status", "--config", str(config),
                                     "--json"], cwd=REPO, capture_output=True, text=True, timeout=30)
            assert status.returncode == 0, status.stderr
            answer = json.loads(status.stdout)
            assert answer["frames_out"] > 0 and answer["model_id"].startswith("tdnn-")
            assert answer["config"]["gateway"]["path"] == str(config)

            recorder = subprocess.Popen([sys.executable, "-m", "dbw_gateway.tools.record", "-o", str(out),
                                         "--key", "cycle", "--config", str(config)], cwd=REPO, text=True,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            wait_until(lambda: len(jsonl(out)) >= 20, 20.0, "20 records from the first daemon")
            first_session = jsonl(out)[0]["session"]

            daemon.stop()                           # SIGTERM: a clean stop, then a fresh daemon
            notify.close()
            notify = stack.enter_context(closing(NotifyListener()))
            daemon = stack.enter_context(run_daemon(config, tmp_path / "gw2.log", notify=notify))
            wait_until(lambda: sum(r["session"] != first_session for r in jsonl(out)) >= 20, 20.0,
                       "20 records from the restarted daemon")
            recorder.send_signal(signal.SIGINT)
            _, stderr = recorder.communicate(timeout=10)
        finally:
            if recorder is not None and recorder.poll() is None:
                recorder.kill()
                recorder.communicate()
    assert recorder.returncode == 0, stderr
    rows = jsonl(out)
    sessions = list(dict.fromkeys(r["session"] for r in rows))
    assert len(sessions) == 2 and sessions[0] == first_session
    for session in sessions:                      # within a session: every record, in order
        seqs = [r["seq"] for r in rows if r["session"] == session]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    restarts = [line for line in stderr.splitlines() if "RESTART dbw/sim/gateway/cycle" in line]
    assert len(restarts) == 1 and sessions[1] in restarts[0]
    assert "GAP" not in stderr
    summary = stderr.splitlines()[-1]
    assert summary.startswith(f"record: {len(rows)} records (cycle {len(rows)})")
    assert "gaps 0 (0 records missing), restarts 1" in summary
