"""GatewayCore: the pure per-cycle step between the planner's command and the ECU (no I/O).

Why pure: like openpilot's carcontroller, the step is fed states and returns what to send, so every
fail-safe path is tested by feeding values, and the loop (gateway/loop.py) only does bus I/O.

Two clocks. The model and eq. (5) run on a grid of the model's own period T (a *grid cycle*: sample
the features → push the delay line → predict ê(t+τ) → validity checks → eq. (5)), whatever the
planner's command rate (20, 50, 100 Hz or jittery). Every planner command is answered at once: the
freshness and vehicle-state checks, the gain schedule and the safety gate run per command with the
latest compensator output, and the gate's rate limits use the true time between commands. A command
starts a grid cycle when the next grid time is due (at most GRID_EARLY_FRACTION of a command interval
early; a command more than T/2 late starts a new grid phase), so the same signals give the same u1 on
the grid at any command rate. The model runs whenever it can (also in pass-through), so telemetry
shows ê and the residual monitor keeps learning whether the model can be trusted, but u1 is applied
only when nothing says otherwise.

The applied share of the correction is computed in one place (`_seam`):
u1 = schedule gain × g × compensator output, with g from the supervisor (`Supervisor`: `gain`, and
`observe(GridObservation)` once per grid cycle, which may return a pass-through reason); the default
`UnitGain` is g = 1.

Pass-through reasons, in priority order (the first that applies is reported):
`stale_reports`, `override`, `ecu_disengaged`, `not_enabled`, `disabled` (mode off), `no_model`,
`warming_up`, `out_of_range`, `non_finite`, `implausible`, `residual_high`, `delay_mismatch` and
`fit_low` (the online estimates, gateway/online.py), `unstable` (the supervisor), `safety`, `shadow`
(mode shadow: everything ran, u1 would have been applied, the planner's command went out unchanged;
the compensator and the gate keep their state as if it had been applied, and the record carries the
would-be correction as `u1_shadow`). In pass-through u is u2
itself, the compensator resets and the next correction ramps in from zero. A non-finite u2 is
`bad_command`: nothing is sent (the gateway never makes up a command).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from .compensator import PI, PiPdCompensator
from .features import FeatureBuffer
from .model_meta import DERIVED_FEATURES, ROLE_FEATURES, TURNING_RADIUS_MIN_SPEED_M_S, check_model_fits
from .online import REASONS as ONLINE_REASONS
from .online import OnlineMonitor, OnlineSettings
from .roles import COMMAND_ROLES, require_roles
from .safety import RESIDUAL_RMS_LIMIT_RAD, SafetyGate, SafetyLimits
from .schedule import AccelerationEstimate, GainSchedule

PASSTHROUGH = "passthrough"
REASONS = ("stale_reports", "override", "ecu_disengaged", "not_enabled", "disabled", "no_model",
           "warming_up", "out_of_range", "non_finite", "implausible", "residual_high", *ONLINE_REASONS,
           "unstable", "safety", "shadow", "bad_command")
MODES = ("on", "shadow", "off")
# Model reasons for which ê exists (and is published) although it is not used.
_E_HAT_REASONS = frozenset(("", "non_finite", "implausible", "residual_high"))

# A command starts the grid cycle that is due at most this fraction of the last command interval
# before it (and never more than this fraction of T): absorbs the jitter of a planner running at T
# (a command 10 ms early at 20 Hz still samples that grid time), while a planner at 50 Hz or 100 Hz
# samples each grid time with the first command at or after it, not the one before.
GRID_EARLY_FRACTION = 0.4

# Flag roles are 0/1; above this they count as set.
_FLAG_SET = 0.5

# Feature sources (the sampling plan is a tuple of (kind, role index) built once).
_ROLE, _COMMAND_IN, _ERROR_IN, _COMMAND_OUT_PREV, _DESIRED_YAW_RATE, _TURNING_RADIUS_INV = range(6)
_DERIVED_KIND = {"command_in": _COMMAND_IN, "error_in": _ERROR_IN, "command_out_prev": _COMMAND_OUT_PREV,
                 "desired_yaw_rate": _DESIRED_YAW_RATE, "turning_radius_inv": _TURNING_RADIUS_INV}
assert set(_DERIVED_KIND) == set(DERIVED_FEATURES)
@dataclass(slots=True)
class GridObservation:
    """What the core saw in one grid cycle, for the supervisor (one object, updated in place)."""

    t: float = math.nan                       # s, grid time of the cycle
    u2: float = math.nan                      # rad, planner's command
    angle: float = math.nan                   # rad, θ, measured steering-wheel angle
    yaw_rate_desired: float = math.nan        # rad/s, γ_d
    yaw_rate: float = math.nan                # rad/s, measured (NaN without the role)
    speed: float = math.nan                   # m/s
    error: float = math.nan                   # rad, e = u2 − θ
    e_hat: float = math.nan                   # rad, ê(t+τ) (NaN when the model did not run)
    u1_before_g: float = 0.0                  # rad, schedule gain × compensator output
    u1_applied: float = 0.0                   # rad, what the gate let through (0 in pass-through)
    u1_shadow: float = math.nan               # rad, in shadow mode the u1 it would have applied
    planner_lateral_error: float = math.nan   # m, the planner's own lateral error (NaN without it)
    reason: str = ""                          # the cycle's pass-through reason, "" when compensated


class Supervisor(Protocol):
    """Decides g, the applied share of the correction on top of kp, ki, kd (contract C)."""

    gain: float

    def observe(self, obs: GridObservation) -> str | None:
        """Once per grid cycle; a pass-through reason (e.g. `unstable`) or None."""
        ...


class UnitGain:
    """The default supervisor: g = 1, never objects."""

    gain = 1.0
    reason = "fixed"

    def observe(self, obs: GridObservation) -> str | None:
        return None



@dataclass(slots=True)
class CycleResult:
    """What one planner command turned into."""

    send: bool          # False only when the planner's command itself is unusable
    u: float            # rad, command for the ECU (u2 itself in pass-through)
    u2: float           # rad, the planner's command
    u1: float           # rad, correction applied (0 in pass-through)
    e_hat: float        # rad, ê(t+τ), NaN when the model did not run
    mode: str           # "PI" | "PD" | "passthrough"
    reason: str         # "" when compensated, else the pass-through reason
    record: dict[str, Any] | None  # telemetry cycle record (without v/seq/session); None until finished


class _Pending:
    """One command's output, kept from `command_output` to `finish_command`: what the bookkeeping
    after the send needs, read at the command (a report handled in between must not change it)."""

    __slots__ = ("open", "tick", "grid_t", "now", "u2", "u", "u1", "e_hat", "mode", "reason", "angle",
                 "speed", "gamma_d", "gain", "u1_before_g", "u1_shadow", "torque", "yaw_rate",
                 "lateral_error", "angle_stamp", "latency_s")

    def __init__(self) -> None:
        self.open = False
        self.tick = False
        self.grid_t = self.now = self.u2 = self.u = self.u1 = self.e_hat = math.nan
        self.mode = self.reason = ""
        self.angle = self.speed = self.gamma_d = self.gain = self.u1_before_g = math.nan
        self.u1_shadow = self.torque = self.yaw_rate = self.lateral_error = math.nan
        self.angle_stamp = self.latency_s = math.nan


class GatewayCore:
    """The per-cycle step. Not thread-safe: the loop calls it under one lock."""

    def __init__(self, *, roles: Iterable[str], predictor: Any | None, compensator: PiPdCompensator,
                 limits: SafetyLimits, period_s: float, wheelbase_m: float, steer_ratio: float,
                 mode: str = "on", timer: Callable[[], float] = time.perf_counter,
                 residual_limit_rad: float = RESIDUAL_RMS_LIMIT_RAD,
                 gain_schedule_m_s: tuple[float, ...] | None = None,
                 gain_schedule_accel_m_s2: tuple[float, ...] | None = None,
                 supervisor: Supervisor | None = None, online: OnlineSettings | None = None):
        role_set = tuple(roles)
        require_roles(role_set, ("measured_angle", "speed"))
        self._report_roles = tuple(r for r in role_set if r not in COMMAND_ROLES)
        self._index = {role: i for i, role in enumerate(self._report_roles)}
        n = len(self._report_roles)
        self._values = [math.nan] * n
        self._stamps = [-math.inf] * n
        self._i_angle = self._index["measured_angle"]
        self._i_speed = self._index["speed"]
        self._i_torque = self._index.get("torque")
        self._i_override = self._index.get("override")
        self._i_ecu = self._index.get("ecu_enabled")
        self._i_desired = self._index.get("desired_yaw_rate")
        self._i_yaw = self._index.get("yaw_rate")
        self._i_lateral = self._index.get("planner_lateral_error")
        self.compensator = compensator
        compensator.set_output_limit(limits.max_correction_rad)
        self.limits = limits
        self.period_s = float(period_s)
        self.wheelbase_m = float(wheelbase_m)
        self.steer_ratio = float(steer_ratio)
        self._staleness_s = limits.staleness_s
        self.residual_limit_rad = float(residual_limit_rad)
        self.schedule = GainSchedule(gain_schedule_m_s, gain_schedule_accel_m_s2)
        self.accel = AccelerationEstimate()
        self._timer = timer
        self.set_mode(mode)
        self.online = OnlineMonitor(self.period_s, None, online)
        self.counters: dict[str, int] = {"cycles": 0, "compensated": 0, **{r: 0 for r in REASONS}}
        self.supervisor = supervisor if supervisor is not None else UnitGain()
        self._observation = GridObservation()
        self._pending = _Pending()        # the command between command_output and finish_command
        self._clipped = 0.0              # u1 wanted − u1 applied at the last command
        self._u_prev = math.nan          # u sent at the last grid cycle (the command_out_prev feature)
        self._grid_next = -math.inf      # s, the next grid time (-inf: the next command starts one)
        self._grid_dt = period_s         # s, true time from the last grid cycle to this one
        self._command_t = -math.inf      # s, time of the last command
        self.grid_cycles = 0
        self.set_predictor(predictor)

    # ------------------------------------------------------------------------------ configuration

    @property
    def supervisor(self) -> Supervisor:
        """Decides g (contract C); `UnitGain` (g = 1) unless one is installed."""
        return self._supervisor

    @supervisor.setter
    def supervisor(self, supervisor: Supervisor) -> None:
        self._supervisor = supervisor
        self._supervised = not isinstance(supervisor, UnitGain)   # the default needs no observation
        self._supervisor_reason = ""

    def supervisor_status(self) -> dict[str, Any] | None:
        """The supervisor's evidence for the status record (None for the default g = 1)."""
        status = getattr(self._supervisor, "status", None)
        return status() if callable(status) else None

    def set_mode(self, mode: str) -> None:
        """`on`, `shadow` or `off` (off = pass-through with reason `disabled`), also at run time."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self.enabled = mode != "off"
        self._shadow = mode == "shadow"

    @property
    def model_id(self) -> str | None:
        return self.predictor.model_id if self.predictor is not None else None

    @property
    def residual_rms(self) -> float:
        """Running RMS of the model's residual, rad (NaN before enough samples or without model)."""
        return self.gate.residual.rms if self.gate.residual is not None else math.nan

    @property
    def limiter_counters(self) -> dict[str, int]:
        return dict(self.gate.output.counters)

    def gain_factor(self, speed: float, accel: float = 0.0) -> float:
        """Share of the correction applied at this speed (m/s) and dv/dt (m/s²), 0 … 1.

        The gain schedule (gateway/schedule.py): u1 fades in and out with speed and out under hard
        braking or acceleration, where a delay-naive planner is tuned around the delay
        (docs/evaluation.md).
        """
        return self.schedule.factor(speed, accel)

    def set_predictor(self, predictor: Any | None) -> None:
        """Install a model (or None): new delay line and gate, compensator reset."""
        meta = predictor.metadata if predictor is not None else None
        if predictor is not None and meta is not None:
            check_model_fits(meta, self._index, self.period_s, model_name=predictor.model_id)
        self.predictor = predictor
        online = self.online              # the delay estimate describes the car: it stays;
        online.fit.reset()                # the fit describes the model: a new model starts over
        online.model_tau_s = meta.tau_s if meta is not None else None
        online.reason = online.verdict()
        self.gate = SafetyGate(self.limits, period_s=self.period_s, wheelbase_m=self.wheelbase_m,
                               steer_ratio=self.steer_ratio, metadata=meta,
                               residual_limit_rad=self.residual_limit_rad)
        # The gate's per-command calls, bound once (the gate's own methods, one call level less)
        self._gate_apply = self.gate.output.apply
        self._gate_passthrough = self.gate.output.reset
        self._e_hat = math.nan
        self._model_reason = "warming_up"
        self._reset_compensator()
        self.accel.reset()
        needed = {self._i_angle, self._i_speed}
        for i in (self._i_override, self._i_ecu, self._i_desired):
            if i is not None:
                needed.add(i)
        if meta is not None:
            self.buffer: FeatureBuffer | None = FeatureBuffer(meta.features, meta.taps, meta.period_s)
            plan = []
            for feature in meta.features:
                if feature in ROLE_FEATURES:
                    plan.append((_ROLE, self._index[feature]))
                    needed.add(self._index[feature])
                elif feature == "turning_radius_inv":
                    plan.append((_TURNING_RADIUS_INV, self._index["yaw_rate"]))
                    needed.add(self._index["yaw_rate"])
                else:
                    plan.append((_DERIVED_KIND[feature], -1))
            self._plan = tuple(plan)
            self._sample = [0.0] * len(plan)
        else:
            self.buffer = None
            self._plan = ()
            self._sample = []
        # The plan split once: (sample slot, role index) copied as they are, and the derived ones
        self._plan_roles = tuple((k, i) for k, (kind, i) in enumerate(self._plan) if kind == _ROLE)
        self._plan_derived = tuple((k, kind, i) for k, (kind, i) in enumerate(self._plan) if kind != _ROLE)
        self._needed = tuple(sorted(needed))
        self._oor_left = 0        # cycles until an out-of-range sample has left the delay line

    # ---------------------------------------------------------------------------------- the cycle

    def on_report(self, values: Mapping[str, float], now: float) -> None:
        """Store the latest SI value of each role with its receipt time (s)."""
        index = self._index
        for role, value in values.items():
            i = index.get(role)
            if i is not None:
                self._values[i] = value
                self._stamps[i] = now

    def on_command(self, u2: float, planner_enabled: bool, now: float,
                   reports: Mapping[str, float] | None = None) -> CycleResult:
        """One planner command (u2 in rad, its enable bit) received at `now` (s): the output and its
        bookkeeping (`command_output`, then `finish_command`), the record filled in.

        `reports`: role values carried by the command frame itself (e.g. desired_yaw_rate), if any.
        """
        result = self.command_output(u2, planner_enabled, now, reports)
        result.record = self.finish_command()
        return result

    def command_output(self, u2: float, planner_enabled: bool, now: float,
                       reports: Mapping[str, float] | None = None) -> CycleResult:
        """The first half of `on_command`: everything the output depends on, and nothing else.

        The loop sends the frame between the two halves, so the ECU does not wait for what only the
        next cycles use (online estimates, the supervisor, the residual record, the telemetry
        record). `record` is None until `finish_command`; calling this again first finishes the
        previous command, so no bookkeeping is ever skipped.
        """
        if self._pending.open:
            self.finish_command()
        t0 = self._timer()
        counters = self.counters
        counters["cycles"] += 1
        if reports:
            self.on_report(reports, now)
        values = self._values
        angle = values[self._i_angle]
        speed = values[self._i_speed]

        if not math.isfinite(u2):
            counters["bad_command"] += 1
            self._reset_compensator()
            self._gate_passthrough(now)
            self._hold(False, math.nan, now, u2, u2, 0.0, math.nan, PASSTHROUGH, "bad_command", angle, speed,
                       math.nan, 0.0, 0.0, math.nan, t0)
            return CycleResult(False, u2, u2, 0.0, math.nan, PASSTHROUGH, "bad_command", None)

        stale = False
        oldest = now - self._staleness_s
        stamps = self._stamps
        for i in self._needed:
            if stamps[i] < oldest:
                stale = True
                break
        if stale:
            self.accel.reset()
        else:
            self.accel.update(stamps[self._i_speed], speed)
        gain = self.schedule.factor(speed, self.accel.value) if self.schedule.active else 1.0

        if self._i_desired is not None:
            gamma_d = values[self._i_desired]
        else:
            gamma_d = speed * math.tan(u2 / self.steer_ratio) / self.wheelbase_m

        grid_t = self._grid_time(now)
        tick = grid_t == grid_t          # not NaN: this command starts a grid cycle
        if tick:
            grid_dt = self._grid_dt
            self.grid_cycles += 1

        # Model: runs on the grid whenever the inputs allow, whatever the pass-through state.
        if self.predictor is None:
            model_reason = "no_model"
        elif stale:
            if self.buffer is not None:
                self.buffer.reset()
            self._oor_left = 0
            model_reason = self._model_reason = "warming_up"
        elif tick:
            model_reason = self._model_reason = self._run_model(u2, angle, speed, gamma_d, grid_t)
        else:
            model_reason = self._model_reason
        e_hat = self._e_hat if model_reason in _E_HAT_REASONS else math.nan

        if stale:
            reason = "stale_reports"
        elif self._i_override is not None and values[self._i_override] > _FLAG_SET:
            reason = "override"
        elif self._i_ecu is not None and not values[self._i_ecu] > _FLAG_SET:
            reason = "ecu_disengaged"
        elif not planner_enabled:
            reason = "not_enabled"
        elif not self.enabled:
            reason = "disabled"
        elif model_reason:
            reason = model_reason
        elif self.online.reason:
            reason = self.online.reason
        else:
            reason = self._supervisor_reason

        u1 = 0.0
        u = u2
        mode = PASSTHROUGH
        u1_before_g = 0.0
        u1_shadow = math.nan
        if reason == "":
            g = self._supervisor.gain
            if not 0.0 <= g <= 1.0:      # a broken supervisor gets no say (NaN included): no correction
                g = 0.0
            if tick:
                compensator = self.compensator
                # Anti-windup: the gate still held u1 back at the grid interval's last command, in the
                # direction the last sample's integration pushed → that increment is taken back.
                if self._clipped * compensator.last_increment > 0.0:
                    compensator.hold_integral()
                self._comp_out, self._branch = compensator.step(e_hat, gamma_d, grid_dt, gain * g)
            u1_before_g, u1_wanted = self._seam(gain, g)
            u, u1, gate_reason = self._gate_apply(u2, u1_wanted, speed, now)
            if gate_reason is not None:
                reason = gate_reason
                u = u2
                u1 = 0.0
            else:
                mode = self._branch
                self._clipped = u1_wanted - u1       # 0 unless the gate cut u1 back
        if reason == "" and self._shadow:
            # Shadow: everything ran and keeps its state as if applied; the planner's command goes out.
            u1_shadow = u1
            u = u2
            u1 = 0.0
            mode = PASSTHROUGH
            reason = "shadow"
            counters["shadow"] += 1
        elif reason:
            counters[reason] += 1
            self._reset_compensator()
            self._gate_passthrough(now)
        else:
            counters["compensated"] += 1
        self._hold(tick, grid_t, now, u2, u, u1, e_hat, mode, reason, angle, speed, gamma_d, gain, u1_before_g,
                   u1_shadow, t0)
        return CycleResult(True, u, u2, u1, e_hat, mode, reason, None)

    def _hold(self, tick: bool, grid_t: float, now: float, u2: float, u: float, u1: float, e_hat: float,
              mode: str, reason: str, angle: float, speed: float, gamma_d: float, gain: float,
              u1_before_g: float, u1_shadow: float, t0: float) -> None:
        """Keep this command's output (and the report values its bookkeeping reads) for `finish_command`."""
        p = self._pending
        p.open = True
        p.tick = tick
        p.grid_t = grid_t
        p.now = now
        p.u2 = u2
        p.u = u
        p.u1 = u1
        p.e_hat = e_hat
        p.mode = mode
        p.reason = reason
        p.angle = angle
        p.speed = speed
        p.gamma_d = gamma_d
        p.gain = gain
        p.u1_before_g = u1_before_g
        p.u1_shadow = u1_shadow
        values = self._values
        p.torque = values[self._i_torque] if self._i_torque is not None else math.nan
        p.yaw_rate = values[self._i_yaw] if self._i_yaw is not None else math.nan
        p.lateral_error = values[self._i_lateral] if self._i_lateral is not None else math.nan
        p.angle_stamp = self._stamps[self._i_angle]
        p.latency_s = self._timer() - t0

    def finish_command(self) -> dict[str, Any]:
        """The second half of `on_command`, after the frame went out: the grid cycle's bookkeeping
        (when the command started one) and the telemetry record, as of that command."""
        p = self._pending
        if not p.open:
            raise RuntimeError("finish_command without a command_output before it")
        p.open = False
        if p.tick:
            self._grid_cycle_end(p)
        record = self._record(p)
        record["u1_shadow"] = p.u1_shadow if p.u1_shadow == p.u1_shadow else None
        return record

    def _seam(self, schedule_gain: float, g: float) -> tuple[float, float]:
        """The applied share of u1, in one place: (schedule gain × output, × g as well)."""
        before_g = schedule_gain * self._comp_out
        return before_g, g * before_g

    def _grid_time(self, now: float) -> float:
        """The grid time this command samples, or NaN when it starts no grid cycle."""
        period = self.period_s
        interval = now - self._command_t
        self._command_t = now
        early = self._grid_next - now
        if early > 0.0:
            if early <= period:
                window = GRID_EARLY_FRACTION * (interval if 0.0 < interval < period else period)
                if early > window:
                    return math.nan
                grid_t = self._grid_next
                self._grid_dt = period
            else:                        # the clock went back: a new grid from here
                grid_t = now
                self._grid_dt = period   # (the delay line restarts on time going back)
        elif early > -0.5 * period:
            grid_t = self._grid_next
            self._grid_dt = period
        else:                            # the first command, or a gap: a new grid phase from here
            grid_t = now
            last = self._grid_next - period
            self._grid_dt = grid_t - last if grid_t - last < math.inf else period
        self._grid_next = grid_t + period
        return grid_t

    def _grid_cycle_end(self, p: _Pending) -> None:
        """After a grid cycle's command: residual record, online estimates, supervisor, command_out_prev."""
        u = p.u
        self._u_prev = u
        residual = self.gate.residual
        if residual is not None:
            # the pair the residual monitor matched at the start of this cycle: ê made τ ago, and the
            # error it should have predicted (realised error + the correction applied then)
            prediction, target = residual.take_match()
        else:
            prediction = target = math.nan
        # the angle's report age at the command that sampled it (the estimator subtracts its mean)
        self.online.tick(p.grid_t, u, p.angle, p.speed, prediction, target, p.now - p.angle_stamp)
        if residual is not None:
            residual.record(p.e_hat, p.u1, p.grid_t)
        if not self._supervised:
            return
        obs = self._observation          # the grid cycle as the supervisor sees it, from the held command
        obs.t, obs.u2, obs.angle, obs.error = p.grid_t, p.u2, p.angle, p.u2 - p.angle
        obs.yaw_rate_desired, obs.yaw_rate, obs.speed = p.gamma_d, p.yaw_rate, p.speed
        obs.e_hat, obs.u1_before_g, obs.u1_applied, obs.u1_shadow = p.e_hat, p.u1_before_g, p.u1, p.u1_shadow
        obs.planner_lateral_error, obs.reason = p.lateral_error, p.reason
        said = self._supervisor.observe(obs)
        if said and said not in self.counters:
            said = "unstable"            # only known reasons are counted; any objection means out
        self._supervisor_reason = said or ""

    def _run_model(self, u2: float, angle: float, speed: float, gamma_d: float, now: float) -> str:
        """Sample, push, check, predict. Returns "" or a model pass-through reason (ê in _e_hat)."""
        values = self._values
        sample = self._sample
        for k, i in self._plan_roles:
            sample[k] = values[i]
        for k, kind, i in self._plan_derived:
            if kind == _COMMAND_IN:
                sample[k] = u2
            elif kind == _ERROR_IN:
                sample[k] = u2 - angle
            elif kind == _COMMAND_OUT_PREV:
                sample[k] = self._u_prev if math.isfinite(self._u_prev) else u2
            elif kind == _DESIRED_YAW_RATE:
                sample[k] = gamma_d
            else:  # _TURNING_RADIUS_INV
                sample[k] = values[i] / speed if abs(speed) >= TURNING_RADIUS_MIN_SPEED_M_S else 0.0
        gate = self.gate
        residual = gate.residual
        buffer = self.buffer
        predictor = self.predictor
        assert residual is not None and buffer is not None and predictor is not None   # with a model
        residual.observe(u2 - angle, now)
        if not buffer.push(sample, now):
            self._oor_left = 0
            return "warming_up"
        if not gate.features_inside(sample):
            self._oor_left = buffer.taps
        elif self._oor_left > 0:
            self._oor_left -= 1
        if self._oor_left > 0:
            return "out_of_range"
        e_hat = predictor.predict(buffer.vector)
        self._e_hat = e_hat
        reason = gate.check_prediction(e_hat)
        if reason is not None:
            return reason
        if residual.high:
            return "residual_high"
        return ""

    def _reset_compensator(self) -> None:
        self.compensator.reset()
        self._comp_out = 0.0             # no output until the next grid cycle computes one
        self._branch = PI
        self._clipped = 0.0              # u1 wanted − u1 applied at the last command

    def _record(self, p: _Pending) -> dict[str, Any]:
        accel = self.accel.value
        u2, e_hat, u = p.u2, p.e_hat, p.u
        angle, torque, speed, gamma_d = p.angle, p.torque, p.speed, p.gamma_d
        # Inline NaN → None (x == x is False only for NaN): decoded CAN values are never infinite,
        # u2 and u are finite except on the bad_command path, ê is checked with isfinite.
        return {
            "t": p.now, "u2": u2 if math.isfinite(u2) else None,
            "e_hat": e_hat if math.isfinite(e_hat) else None, "u1": p.u1,
            "u": u if math.isfinite(u) else None, "mode": p.mode, "reason": p.reason,
            "angle": angle if angle == angle else None,
            "torque": torque if torque == torque else None,
            "speed": speed if speed == speed else None,
            "yaw_rate_desired": gamma_d if gamma_d == gamma_d else None,
            "gain": p.gain, "accel": accel if accel == accel else None,
            "g": self._supervisor.gain, "g_reason": getattr(self._supervisor, "reason", ""),
            "latency_s": p.latency_s,
        }
