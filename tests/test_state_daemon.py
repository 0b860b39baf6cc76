"""The learnt state survives a restart of the real `dbw-gateway run` process (issue 11 item 3, issue
12 item 2): the first process saves it on SIGTERM, the second takes it back and goes on from it.

The adaptation's windows are shortened to 1 s so that a few seconds of driving leave a measurable
baseline (g = 0 evidence) in the state file; the second process must add to that baseline, not start
a new one.
"""

from __future__ import annotations

import json
import signal
from contextlib import closing
from pathlib import Path

import pytest
import yaml

from tests.support_daemon import CYCLE_S, Drive, RemoteCanServer, gateway_config, run_daemon, wait_until


def _run_and_stop(config: Path, log: Path, planner: RemoteCanServer, vehicle: RemoteCanServer,
                  state: Path, drive_s: float) -> dict:
    """One daemon process: `drive_s` seconds of commands through it, then SIGTERM (its final save)."""
    # no NOTIFY_SOCKET, so no READY=1 to wait for: the frames through the gateway say it runs
    with run_daemon(config, log) as proc, closing(Drive(planner, vehicle)) as drive:
        frames = round(drive_s / CYCLE_S)
        wait_until(lambda: len(drive.at_ecu) >= frames, 30.0, f"{frames} commands through the gateway")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
    assert "Traceback" not in log.read_text()
    return json.loads(state.read_text())


@pytest.mark.slow
def test_the_gain_evidence_survives_a_restart_of_the_daemon(tmp_path: Path, servers) -> None:
    planner, vehicle = servers
    config = gateway_config(tmp_path, planner, vehicle)
    data = yaml.safe_load(config.read_text())
    state = tmp_path / "state.json"
    data["state"] = {"path": str(state)}
    data["adaptation"] = {"enabled": True, "initial_gain": 0.0, "window_s": 1.0}
    config.write_text(yaml.safe_dump(data, sort_keys=False))

    first = _run_and_stop(config, tmp_path / "gw1.log", planner, vehicle, state, 4.0)
    gain1 = first["sections"]["adaptation"]["gain"]
    assert gain1["g"] == 0.0 and gain1["baseline"]["duration_s"] >= 2.0 and gain1["baseline_sums"][3] >= 2
    assert "online" in first["sections"]
    assert first["key"]["vehicle_id"] == data["telemetry"]["vehicle_id"]

    # The second process starts from the saved baseline: its windows add to the first one's.
    second = _run_and_stop(config, tmp_path / "gw2.log", planner, vehicle, state, 4.0)
    gain2 = second["sections"]["adaptation"]["gain"]
    assert gain2["baseline_sums"][3] >= gain1["baseline_sums"][3] + 2
    assert gain2["baseline"]["duration_s"] >= gain1["baseline"]["duration_s"] + 2.0
    assert gain2["baseline_sums"][2] > gain1["baseline_sums"][2]     # cycles: counted on, not anew
