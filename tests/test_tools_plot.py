"""`plot`: the sliding window and the headless --save PNG against the real gateway."""

from __future__ import annotations

import io
import math
import re

import pytest

from dbw_gateway.tools import plot
from tests import telemetry_support as ts
from tests.telemetry_support import ThreadedTool, cycle_record, endpoint, reaped, tool_args


def test_sliding_window_keeps_the_last_seconds_in_degrees():
    window = plot.SlidingWindow(1.0)
    for seq in range(41):                               # 2 s at 20 Hz
        window.add({**cycle_record(seq), "u2": math.radians(seq), "e_hat": None})
    assert window.t[0] == pytest.approx(1.0) and window.t[-1] == pytest.approx(2.0)
    assert list(window.values["u2"]) == pytest.approx([float(s) for s in range(20, 41)])
    assert all(math.isnan(v) for v in window.values["e_hat"])   # no prediction: a gap, not a zero
    assert len(window) == 21


def test_sliding_window_starts_over_when_the_gateway_clock_goes_back():
    window = plot.SlidingWindow(10.0)
    for seq in range(5):
        window.add(cycle_record(seq + 100))
    window.add(cycle_record(0, session="new"))
    assert len(window) == 1 and window.cleared == 1
    window.add({"v": "1.0", "seq": 1, "session": "new"})        # no time: not plottable, skipped
    assert len(window) == 1


def test_plot_save_writes_a_png_of_the_live_records(rig, tmp_path):
    matplotlib_image = pytest.importorskip("matplotlib.image")
    png = tmp_path / "live.png"
    err = io.StringIO()
    tool = ThreadedTool(plot.run, tool_args(plot, "--connect", endpoint(rig.port), "--save", str(png),
                                            "--count", "30"), err=err)
    assert rig.wait_for_subscriber()
    rig.drive(30)
    assert tool.join() == 0
    image = matplotlib_image.imread(png)
    assert image.shape[:2] == (600, 1000)
    assert image[..., :3].std() > 0.05                   # lines drawn, not a blank canvas
    assert f"plot: 30 records on dbw/sim/gateway/cycle, 30 in the window; gaps 0 (0 records missing), " \
           f"restarts 0; wrote {png}" in err.getvalue()


def test_plot_save_with_nothing_received_says_so(tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "empty.png"
    err = io.StringIO()
    port = ts.free_port()
    code = plot.run(tool_args(plot, "--connect", endpoint(port), "--save", str(png), "--duration", "0.3"), err=err)
    assert code == 1 and png.exists()
    assert f"plot: no records on dbw/sim/gateway/cycle (connect {endpoint(port)})" in err.getvalue()


def test_plot_live_mode_redraws_while_records_arrive(rig):
    """The interactive path (redraw every 0.2 s) on the non-GUI Agg backend: it must run, not crash."""
    import os
    import subprocess
    import sys

    pytest.importorskip("matplotlib")
    proc = subprocess.Popen([sys.executable, "-m", "dbw_gateway.tools.plot", "--connect", endpoint(rig.port), "--count", "20",
                             "--window", "0.5"], cwd=ts.REPO, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env={**os.environ, "MPLBACKEND": "Agg"})
    with reaped(proc):
        assert rig.wait_for_subscriber(timeout=15.0)
        rig.drive(20)
        _, stderr = proc.communicate(timeout=20)
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr
    # 20 records 0.05 s apart (gateway clock, real time here), a 0.5 s window: about the last 11 remain
    kept = re.search(r"plot: 20 records on dbw/sim/gateway/cycle, (\d+) in the window; gaps 0", stderr)
    assert kept and 8 <= int(kept.group(1)) <= 12, stderr
