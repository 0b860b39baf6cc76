"""`plot`: live plot of u2, u, the measured angle and ê over a sliding window (matplotlib).

    python -m dbw_gateway.tools.plot                                  # a window, redrawn 5×/s
    python -m dbw_gateway.tools.plot --save run.png --duration 10     # headless: collect 10 s, write, exit

matplotlib is the `plot` extra and is imported only here, only when the tool runs.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any, TextIO

from dbw_gateway.errors import UserError
from dbw_gateway.outputs import check_figure

from . import common

SERIES = ("u2", "u", "angle", "e_hat", "u1")   # rad; drawn in degrees
REDRAW_S = 0.2
DEFAULT_SAVE_DURATION_S = 10.0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = "Live plot of u2, u, measured angle and predicted error ê."
    parser.add_argument("--window", type=common.positive_float, default=20.0, metavar="S",
                        help="sliding window length in seconds of gateway time (default 20)")
    parser.add_argument("--save", type=Path, metavar="PNG",
                        help=f"headless: collect --duration seconds (default {DEFAULT_SAVE_DURATION_S:g}), "
                             f"write the PNG and exit")
    parser.add_argument("--key", metavar="EXPR", help="cycle key expression or leaf (default: cycle)")
    common.add_run_args(parser)
    common.add_connection_args(parser)
    parser.set_defaults(func=run)


class SlidingWindow:
    """The last `window_s` seconds (record time `t`) of each series, in degrees; None → NaN (a gap)."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self.t: deque[float] = deque()
        self.values: dict[str, deque[float]] = {name: deque() for name in SERIES}
        self.cleared = 0

    def add(self, record: dict[str, Any]) -> None:
        t = record.get("t")
        if not isinstance(t, (int, float)):
            return
        if self.t and t < self.t[-1]:     # the gateway clock went back (restart, new simulation)
            self.clear()
        self.t.append(float(t))
        for name in SERIES:
            value = record.get(name)
            self.values[name].append(math.degrees(value) if isinstance(value, (int, float)) else math.nan)
        while self.t and self.t[-1] - self.t[0] > self.window_s:
            self.t.popleft()
            for series in self.values.values():
                series.popleft()

    def clear(self) -> None:
        self.t.clear()
        for series in self.values.values():
            series.clear()
        self.cleared += 1

    def __len__(self) -> int:
        return len(self.t)


class Figure:
    """Two stacked axes: commands and measured angle on top, ê and u1 below (deg)."""

    def __init__(self, headless: bool, title: str) -> None:
        import matplotlib
        if headless:
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        self.plt = plt
        self.fig, (self.top, self.bottom) = plt.subplots(2, 1, sharex=True, figsize=(10, 6))
        self.fig.suptitle(title)
        self.lines = {
            "u2": self.top.plot([], [], label="u2 planner command")[0],
            "u": self.top.plot([], [], label="u sent to ECU")[0],
            "angle": self.top.plot([], [], label="measured angle")[0],
            "e_hat": self.bottom.plot([], [], label="ê predicted error")[0],
            "u1": self.bottom.plot([], [], label="u1 correction", alpha=0.7)[0],
        }
        self.top.set_ylabel("steering-wheel angle [deg]")
        self.bottom.set_ylabel("error / correction [deg]")
        self.bottom.set_xlabel("time relative to the latest record [s]")
        for ax in (self.top, self.bottom):
            ax.grid(True, alpha=0.3)
            ax.legend(loc="upper left", fontsize="small")
        if not headless:
            plt.ion()
            plt.show(block=False)

    def draw(self, window: SlidingWindow) -> None:
        if not window.t:
            return
        latest = window.t[-1]
        x = [t - latest for t in window.t]
        for name, line in self.lines.items():
            line.set_data(x, list(window.values[name]))
        for ax in (self.top, self.bottom):
            ax.relim()
            ax.autoscale_view()
        self.top.set_xlim(-window.window_s, 0.0)

    def pause(self) -> None:
        self.plt.pause(0.001)

    def save(self, path: Path) -> None:
        try:
            self.fig.savefig(path, dpi=100)
        except OSError as exc:
            raise UserError(f"{path}: cannot write: {exc.strerror}") from None


def run(args: argparse.Namespace, err: TextIO | None = None) -> int:
    err = err or sys.stderr
    target = common.resolve_target(args)
    key_expr = target.key(args.key, "cycle")
    check_figure(args.save, "--save")
    duration = args.duration
    if args.save is not None and duration is None and args.count is None:
        duration = DEFAULT_SAVE_DURATION_S
    figure = Figure(headless=args.save is not None, title=key_expr)
    window = SlidingWindow(args.window)
    decoder = common.RecordDecoder("plot", err)
    tracker = common.SeqTracker()
    next_draw = 0.0

    def redraw_if_due() -> None:
        nonlocal next_draw
        if args.save is None and time.monotonic() >= next_draw:
            next_draw = time.monotonic() + REDRAW_S
            figure.draw(window)
            figure.pause()

    received = 0
    session = common.open_tool_session(target)
    subscription = common.Subscription(session, key_expr, decoder)
    with common.StopOnSignals():
        try:
            for item in subscription.records(duration, args.count, redraw_if_due):
                received += 1
                event = tracker.observe(item.key, item.record)
                if event:
                    print(f"plot: {event}", file=err, flush=True)
                window.add(item.record)
        except KeyboardInterrupt:
            pass
        finally:
            common.close_session("plot", session, subscription, err)
    if args.save is not None:
        figure.draw(window)
        figure.save(args.save)
    print(f"plot: {received} records on {key_expr}, {len(window)} in the window; {tracker.summary()}"
          + (f"; wrote {args.save}" if args.save is not None else "")
          + (f"; refused {decoder.refused} of an unknown schema version" if decoder.refused else ""),
          file=err, flush=True)
    if received == 0:
        print(f"plot: no records on {key_expr} (connect {', '.join(target.connect)})", file=err, flush=True)
        return 1
    return 1 if decoder.refused else 0


def main(argv: list[str] | None = None) -> int:
    return common.tool_main("plot", configure, run, argv)


if __name__ == "__main__":
    sys.exit(main())
