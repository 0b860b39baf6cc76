"""Load and validate the gateway's YAML configuration into frozen dataclasses, before any bus opens.

Why so strict: the gateway sits between the planner and the steering ECU. A typo that silently
falls back to a default (a gain, a limit, a signal name) would change what the car does, so every
key is known, every required key is present, and every problem is one line that names the file and
the dotted key (`dbw_gateway.errors.UserError`, exit 2). Units are in the key names (`*_deg`, `*_deg_s`);
inside the dataclasses everything is SI (rad, rad/s, m, m/s², s) and the field names say so.

A configured model that is missing, corrupt, unpinned-but-mismatching its sha256, shaped differently
from its metadata, sampled at another period than the compensator, or asking for a feature the role
map cannot provide is a configuration error (for `check` and at the start of `run`); the graph
checks live with the predictor (`predictor.open_model`), whose session the gateway then runs.
`model: null` or `compensator.mode: off` configure a deliberate pass-through gateway; `mode: shadow`
runs everything but sends the planner's command unchanged. The YAML
reading and the section reader are in gateway/config_input.py.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import cantools

from .adaptation import AdaptationSettings
from .buslink import DEFAULT_WAIT_S as DEFAULT_BUS_WAIT_S
from .config_input import Section, kind, read_yaml, shown
from .errors import UserError
from .guard import GuardSettings
from .model_meta import ModelMetadata, check_model_fits
from .online import OnlineSettings
from .roles import (
    KNOWN_ROLES,
    RoleSignal,
    check_command_copy,
    require_roles,
    resolve_role,
)
from .schedule import ramp_points
from .telemetry.settings import TelemetrySettings, endpoint_problem

if TYPE_CHECKING:
    from onnxruntime import InferenceSession

SCHEMA_VERSION = 1

# python-can keyword arguments a bus section may carry besides interface/channel. A closed list so a
# typo ("bitrat") is an error instead of a silently ignored kwarg.
BUS_OPTIONS = frozenset({
    "bitrate", "data_bitrate", "fd", "can_filters", "ignore_rx_error_frames", "local_loopback",
    "preserve_timestamps", "rx_queue_size", "app_name", "serial", "poll_interval", "timing",
    "sjw_abr", "tseg1_abr", "tseg2_abr", "sjw_dbr", "tseg1_dbr", "tseg2_dbr", "state",
    "tty_baudrate", "sleep_after_open", "host", "port", "protocol", "ssl_context",
})

# Sanity bounds against typos, not tuned limits (the evaluation sweeps gains inside these).
MAX_KP = 2.0            # dimensionless; the quick loop model oscillates from kp ≈ 0.7
MAX_KI_PER_S = 20.0     # 1/s
MAX_KD_S = 2.0          # s
MAX_PERIOD_S = 1.0      # a steering cycle slower than 1 Hz is not a control loop
# limits.staleness_s at most this: the Dataspeed ECU drops out after 100 ms without a command, so a
# command or report older than that describes a loop the ECU has already left. (The shipped configs
# use exactly 0.1 s.)
MAX_STALENESS_S = 0.1
MAX_BUS_WAIT_S = 3600.0  # waiting longer than an hour in one process helps nobody: exit, be restarted


@dataclass(frozen=True)
class BusConfig:
    """One python-can bus, in python-can's own words."""

    interface: str
    channel: str | int
    options: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments for `can.Bus(**kwargs)`."""
        return {"interface": self.interface, "channel": self.channel, **self.options}

    def same_bus(self, other: BusConfig) -> bool:
        return self.interface == other.interface and str(self.channel) == str(other.channel)

    def describe(self) -> str:
        opts = "".join(f", {k}={shown(v)}" for k, v in sorted(self.options.items()))
        return f"{self.interface}:{self.channel}{opts}"


@dataclass(frozen=True)
class ModelConfig:
    """A validated model file: the gateway only ever loads a model that passed these checks."""

    path: Path
    sha256: str                    # the file's actual sha256
    pinned: bool                   # True when the config pinned it (and it matched)
    metadata: ModelMetadata
    # The checked onnxruntime session the predictor runs: opened once per load (start, reload).
    session: InferenceSession = field(repr=False, compare=False)

    @property
    def model_id(self) -> str:
        return f"{self.metadata.network}-{self.sha256[:12]}"


@dataclass(frozen=True)
class VehicleConfig:
    wheelbase_m: float
    steer_ratio: float             # steering-wheel angle / road-wheel angle


# compensator.mode: `on` applies the correction; `shadow` computes everything (model, eq. (5), the
# gate, online estimates) but sends the planner's command unchanged and publishes the u1 it would
# have sent; `off` is a pass-through gateway (reason `disabled`). One key, three words: the old
# `enabled: true|false` is refused with a line that says which mode it meant.
COMPENSATOR_MODES = ("on", "shadow", "off")
# Bounds of `online:` (typo guards): a tolerance above 0.5 s would accept any delay the estimator can
# find (it searches 0 … 1 s); CE is at most 1.
MAX_DELAY_TOLERANCE_S = 0.5


@dataclass(frozen=True)
class StateConfig:
    """Where the learnt state (online estimates, the guard's gain) is kept; None = memory only."""

    path: Path | None


@dataclass(frozen=True)
class CompensatorConfig:
    mode: str                      # "on" | "shadow" | "off"
    kp: float                      # dimensionless
    ki: float                      # 1/s (PI branch)
    kd: float                      # s (PD branch)
    period_s: float                # T
    yaw_rate_threshold_rad_s: float  # w0
    # speed gain schedule, m/s: (v_on, v_full) or (v_on, v_full, v_taper, v_off); None = full gain
    gain_schedule_m_s: tuple[float, ...] | None = None
    # speed-change gain schedule, m/s²: (a_full, a_off), u1 fades out as |dv/dt| grows; None = off
    gain_schedule_accel_m_s2: tuple[float, ...] | None = None


@dataclass(frozen=True)
class LimitsConfig:
    max_correction_rad: float        # |u1|
    max_correction_rate_rad_s: float  # |du1/dt|
    max_command_rad: float           # |u|
    max_lateral_accel_m_s2: float
    staleness_s: float


@dataclass(frozen=True)
class BridgeConfig:
    forward: bool                  # user-space forwarding of every other frame, both ways


@dataclass(frozen=True)
class GatewayConfig:
    """The whole validated configuration. Build variants with `dataclasses.replace`."""

    path: Path
    planner_bus: BusConfig
    vehicle_bus: BusConfig
    dbc_path: Path
    roles: Mapping[str, RoleSignal]
    model: ModelConfig | None
    vehicle: VehicleConfig
    compensator: CompensatorConfig
    limits: LimitsConfig
    bridge: BridgeConfig
    telemetry: TelemetrySettings
    database: cantools.database.can.Database = field(repr=False, compare=False)
    warnings: tuple[str, ...] = ()
    adaptation: AdaptationSettings = AdaptationSettings()   # section `adaptation:` (optional)
    guard: GuardSettings = GuardSettings()                  # section `guard:` (optional)
    online: OnlineSettings = OnlineSettings()               # section `online:` (optional)
    state: StateConfig = StateConfig(None)                  # section `state:`
    # How long a bus that cannot open (or was lost) is waited for before the daemon exits 3
    # (optional `buses.wait_s`, gateway/buslink.py).
    bus_wait_s: float = DEFAULT_BUS_WAIT_S

    @property
    def shared_bus(self) -> bool:
        """One physical bus for planner and ECU (distinct command IDs, no forwarding)."""
        return self.planner_bus.same_bus(self.vehicle_bus)

    @property
    def passthrough_only(self) -> bool:
        return self.model is None or self.compensator.mode == "off"


# --------------------------------------------------------------------------------------- the loader


def load_config(path: str | Path, *, validate_model: bool = True) -> GatewayConfig:
    """Read, validate and convert to SI. Raises `UserError` (one line) on any problem.

    `validate_model=False` skips opening the model file (the simulator and the data recorder read
    the same file to learn buses, DBC and roles before any model exists); `model` is then None.
    """
    file = Path(path)
    top = Section(file, "", read_yaml(file))
    base = file.resolve().parent
    warnings: list[str] = []

    schema = top.raw("schema")
    if schema != SCHEMA_VERSION:
        raise top.error("schema", f"this gateway reads schema {SCHEMA_VERSION}, got {shown(schema)}")

    buses = top.section("buses")
    planner_bus = _bus(buses.section("planner"))
    vehicle_bus = _bus(buses.section("vehicle"))
    bus_wait_s = buses.number("wait_s", low=0.0, high=MAX_BUS_WAIT_S) if buses.has("wait_s") \
        else DEFAULT_BUS_WAIT_S
    buses.finish()

    dbc_path = _path(base, top.string("dbc"))
    database = _load_dbc(file, dbc_path)
    roles = _roles(top.section("roles"), database, dbc_path)

    vehicle_sec = top.section("vehicle")
    vehicle = VehicleConfig(
        wheelbase_m=vehicle_sec.number("wheelbase_m", low=0.0, low_open=True, high=20.0),
        steer_ratio=vehicle_sec.number("steer_ratio", low=0.0, low_open=True, high=100.0),
    )
    vehicle_sec.finish()

    comp = top.section("compensator")
    if comp.has("enabled"):
        raise comp.error("enabled", "replaced by compensator.mode: on | shadow | off "
                                    "(enabled: true is mode: on, enabled: false is mode: off)")
    compensator = CompensatorConfig(
        mode=_choice(comp, "mode", COMPENSATOR_MODES),
        kp=comp.number("kp", low=0.0, high=MAX_KP),
        ki=comp.number("ki", low=0.0, high=MAX_KI_PER_S),
        kd=comp.number("kd", low=0.0, high=MAX_KD_S),
        period_s=comp.number("period_s", low=0.0, low_open=True, high=MAX_PERIOD_S),
        yaw_rate_threshold_rad_s=math.radians(comp.number("yaw_rate_threshold_deg_s", low=0.0, low_open=True)),
        gain_schedule_m_s=_speed_band(comp, "gain_schedule_speed_kmh") if comp.has("gain_schedule_speed_kmh")
        else None,
        gain_schedule_accel_m_s2=_accel_band(comp, "gain_schedule_accel_m_s2")
        if comp.has("gain_schedule_accel_m_s2") else None,
    )
    comp.finish()

    limits = _limits(top.section("limits"), roles["command_out"], database, file)

    bridge_sec = top.section("bridge")
    bridge = BridgeConfig(forward=bridge_sec.boolean("forward"))
    bridge_sec.finish()

    telemetry = _telemetry(top.section("telemetry"))
    adaptation = _adaptation(top.section("adaptation")) if top.has("adaptation") else AdaptationSettings()
    guard = _guard(top.section("guard")) if top.has("guard") else GuardSettings()
    online = _online(top.section("online")) if top.has("online") else OnlineSettings()
    if top.has("state"):
        state = _state(top.section("state"), base)
    else:
        state = StateConfig(None)
        warnings.append("state: absent: online estimates are kept in memory only (state.path: null "
                        "says so explicitly)")

    model_value = top.raw("model")
    model: ModelConfig | None = None
    if model_value is None:
        warnings.append("model: null: the gateway runs in pass-through (no compensation)")
    else:
        model_sec = Section(file, "model", model_value)
        model_path = _path(base, model_sec.string("path"))
        pinned = model_sec.raw("sha256")
        if pinned is not None and (not isinstance(pinned, str) or not re.fullmatch(r"[0-9a-fA-F]{64}", pinned)):
            raise model_sec.error("sha256", f"expected 64 hex digits or null, got {kind(pinned)}")
        model_sec.finish()
        if validate_model:
            model = validate_model_file(model_path, pinned.lower() if pinned else None, file)
            if not model.pinned:
                warnings.append(f"model.sha256 is null: {model_path.name} is not pinned "
                                f"(sha256 {model.sha256})")
            check_model_fits(model.metadata, roles, compensator.period_s, model_name=model.path.name,
                             where=f"{file}: ")
    if compensator.mode == "off":
        warnings.append("compensator.mode: off: the gateway runs in pass-through")
    elif compensator.mode == "shadow":
        warnings.append("compensator.mode: shadow: the planner's command goes out unchanged; "
                        "telemetry carries the correction it would have sent (u1_shadow)")

    top.finish()

    _check_command_pair(roles, database, planner_bus, vehicle_bus, file)

    return GatewayConfig(
        path=file, planner_bus=planner_bus, vehicle_bus=vehicle_bus, dbc_path=dbc_path,
        roles=MappingProxyType(roles), model=model, vehicle=vehicle, compensator=compensator,
        limits=limits, bridge=bridge, telemetry=telemetry, database=database, warnings=tuple(warnings),
        adaptation=adaptation, guard=guard, online=online, state=state,
        bus_wait_s=bus_wait_s,
    )


def _choice(sec: Section, name: str, choices: tuple[str, ...]) -> str:
    value = sec.raw(name)
    if value is False and "off" in choices:
        value = "off"       # YAML 1.1 reads a bare `off` as false, `on` as true
    elif value is True and "on" in choices:
        value = "on"
    if not isinstance(value, str) or value not in choices:
        raise sec.error(name, f"expected one of {' | '.join(choices)}, got {kind(value)}")
    return value


def _online(sec: Section) -> OnlineSettings:
    """`online:` pass-through tolerances of the online estimates (gateway/online.py)."""
    defaults = OnlineSettings()
    settings = OnlineSettings(
        delay_tolerance_s=sec.number("delay_tolerance_s", low=0.0, low_open=True, high=MAX_DELAY_TOLERANCE_S)
        if sec.has("delay_tolerance_s") else defaults.delay_tolerance_s,
        min_ce=sec.number("min_ce", high=1.0) if sec.has("min_ce") else defaults.min_ce,
    )
    sec.finish()
    return settings


def _state(sec: Section, base: Path) -> StateConfig:
    """`state: {path: FILE | null}`: the state file (relative to the config file), null = memory only."""
    value = sec.raw("path")
    if value is None:
        sec.finish()
        return StateConfig(None)
    path = _path(base, sec.string("path"))
    sec.finish()
    if path.exists() and not path.is_file():
        raise sec.error("path", f"{path} exists and is not a file")
    return StateConfig(path)


def _adaptation(sec: Section) -> AdaptationSettings:
    """`adaptation:` (gateway/adaptation.py); every key optional, defaults in AdaptationSettings."""
    d = AdaptationSettings()
    settings = AdaptationSettings(
        enabled=sec.boolean("enabled") if sec.has("enabled") else d.enabled,
        initial_gain=sec.number("initial_gain", low=0.0, high=1.0) if sec.has("initial_gain") else d.initial_gain,
        step=sec.number("step", low=0.0, low_open=True, high=1.0) if sec.has("step") else d.step,
        window_s=sec.number("window_s", low=1.0, high=600.0) if sec.has("window_s") else d.window_s,
        osc_try_per_min=sec.number("osc_try_per_min", low=0.0, low_open=True, high=600.0)
        if sec.has("osc_try_per_min") else d.osc_try_per_min,
    )
    sec.finish()
    return settings


def _guard(sec: Section) -> GuardSettings:
    """`guard:` (gateway/guard.py); every key optional, defaults in GuardSettings."""
    d = GuardSettings()
    settings = GuardSettings(
        enabled=sec.boolean("enabled") if sec.has("enabled") else d.enabled,
        calm_time_s=sec.number("calm_time_s", low=0.0, low_open=True, high=600.0)
        if sec.has("calm_time_s") else d.calm_time_s,
        half_period_max_s=sec.number("half_period_max_s", low=0.0, low_open=True, high=5.0)
        if sec.has("half_period_max_s") else d.half_period_max_s,
    )
    sec.finish()
    return settings


def _accel_band(sec: Section, name: str) -> tuple[float, ...]:
    """[a_full, a_off] in m/s² of |dv/dt|, increasing, >= 0."""
    return _band(sec, name, (2,), "[a_full, a_off] in m/s² of |dv/dt|", "0 <= a_full < a_off", 1.0)


def _speed_band(sec: Section, name: str) -> tuple[float, ...]:
    """[v_on, v_full] or [v_on, v_full, v_taper, v_off] in km/h, increasing, >= 0 -> m/s."""
    return _band(sec, name, (2, 4), "[v_on, v_full] or [v_on, v_full, v_taper, v_off] in km/h",
                 "increasing speeds >= 0", 3.6)


def _band(sec: Section, name: str, counts: tuple[int, ...], shape: str, rule: str,
          units_per_si: float) -> tuple[float, ...]:
    """A gain-schedule band: the shape is read here, the rule is the schedule's own (`ramp_points`)."""
    value = sec.raw(name)
    if (not isinstance(value, list) or len(value) not in counts
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)):
        raise sec.error(name, f"expected {shape}, got {kind(value)}")
    points = [float(v) for v in value]
    try:
        ramp_points(points, counts, name)
    except ValueError:
        raise sec.error(name, f"needs {rule}, got {points}") from None
    return tuple(v / units_per_si for v in points)


def _path(base: Path, value: str) -> Path:
    p = Path(value).expanduser()
    return p if p.is_absolute() else (base / p).resolve()


def _bus(sec: Section) -> BusConfig:
    import can  # runtime dependency; imported here only to keep `import dbw_gateway.config` light

    interface = sec.string("interface")
    if interface not in can.VALID_INTERFACES:
        raise sec.error("interface", f"{shown(interface)} is not a python-can interface "
                                     f"(known: {', '.join(sorted(can.VALID_INTERFACES))})")
    channel = sec.raw("channel")
    if isinstance(channel, bool) or not isinstance(channel, (str, int)) or channel == "":
        raise sec.error("channel", f"expected a string or integer, got {kind(channel)}")
    options = {}
    for name in sec.data:
        if name in ("interface", "channel"):
            continue
        if name not in BUS_OPTIONS:
            if name == "receive_own_messages":
                raise sec.error(name, "not allowed: the gateway would receive its own frames back "
                                      "and forward or compensate them again")
            raise sec.error(name, f"unknown key (python-can options allowed here: "
                                  f"{', '.join(sorted(BUS_OPTIONS))})")
        options[name] = sec.raw(name)
    sec.finish()
    return BusConfig(interface=interface, channel=channel, options=MappingProxyType(options))


def _load_dbc(file: Path, dbc_path: Path) -> cantools.database.can.Database:
    if not dbc_path.is_file():
        raise UserError(f"{file}: dbc: file not found: {dbc_path}")
    try:
        db = cantools.database.load_file(str(dbc_path), strict=True)
    except Exception as exc:  # cantools raises several parser/format error types
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UserError(f"{dbc_path}: DBC does not load in strict mode ({first})") from None
    if not isinstance(db, cantools.database.can.Database):
        raise UserError(f"{dbc_path}: not a CAN database")
    return db


def _roles(sec: Section, db: cantools.database.can.Database, dbc_path: Path) -> dict[str, RoleSignal]:
    where = f"{sec.file}: "
    for role in sec.data:
        if role not in KNOWN_ROLES:
            raise UserError(f"{where}roles.{str(role)[:80]}: unknown role (known: {', '.join(KNOWN_ROLES)})")
    require_roles(sec.data, where=where)
    roles: dict[str, RoleSignal] = {}
    for role in KNOWN_ROLES:
        if role not in sec.data:
            continue
        entry = sec.section(role)
        message_name = entry.string("message")
        signal_name = entry.string("signal")
        entry.finish()
        roles[role] = resolve_role(db, role, message_name, signal_name, where=where, dbc_name=dbc_path.name)
    sec.finish()
    return roles


def _limits(sec: Section, command_out: RoleSignal, db: cantools.database.can.Database,
            file: Path) -> LimitsConfig:
    limits = LimitsConfig(
        max_correction_rad=math.radians(sec.number("max_correction_deg", low=0.0, low_open=True)),
        max_correction_rate_rad_s=math.radians(sec.number("max_correction_rate_deg_s", low=0.0, low_open=True)),
        max_command_rad=math.radians(sec.number("max_command_deg", low=0.0, low_open=True)),
        max_lateral_accel_m_s2=sec.number("max_lateral_accel_m_s2", low=0.0, low_open=True),
        staleness_s=sec.number("staleness_s", low=0.0, low_open=True, high=MAX_STALENESS_S),
    )
    sec.finish()
    if limits.max_correction_rad > limits.max_command_rad:
        raise sec.error("max_correction_deg", "must not exceed limits.max_command_deg")
    # The cap must be encodable: cantools refuses values outside the signal's DBC range.
    signal = db.get_message_by_name(command_out.message).get_signal_by_name(command_out.signal)
    for bound in (signal.minimum, signal.maximum):
        if bound is not None and abs(bound) * command_out.si_factor < limits.max_command_rad - 1e-12:
            raise sec.error("max_command_deg", f"exceeds the range of {command_out.message}."
                                               f"{command_out.signal} in the DBC "
                                               f"([{signal.minimum}, {signal.maximum}] {signal.unit})")
    return limits


def load_telemetry_settings(path: str | Path) -> TelemetrySettings:
    """The `telemetry:` section alone, keys it leaves out at their defaults.

    For the subscriber tools: they read a gateway's config for its endpoints and keys and need
    nothing else from it; what they read is checked exactly as the gateway checks it.
    """
    file = Path(path)
    data = read_yaml(file)
    if not isinstance(data, dict) or data.get("telemetry") is None:
        raise UserError(f"{file}: no 'telemetry' section")
    return _telemetry(Section(file, "telemetry", data["telemetry"]), defaults=TelemetrySettings())


def _telemetry(sec: Section, defaults: TelemetrySettings | None = None) -> TelemetrySettings:
    if defaults is not None:  # keys the section leaves out keep these values
        given = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(defaults).items()}
        sec = Section(sec.file, sec.dotted, {**given, **sec.data})
    mode = sec.string("mode")
    if mode not in ("peer", "client"):
        raise sec.error("mode", f"expected 'peer' or 'client', got {shown(mode)}")
    settings = TelemetrySettings(
        enabled=sec.boolean("enabled"),
        vehicle_id=_key_chunk(sec, "vehicle_id"),
        key_prefix=_key_chunk(sec, "key_prefix"),
        mode=mode,
        listen=_endpoints(sec, "listen"),
        connect=_endpoints(sec, "connect"),
        multicast_scouting=sec.boolean("multicast_scouting"),
        status_period_s=sec.number("status_period_s", low=0.0, low_open=True, high=60.0),
        required=sec.boolean("required") if sec.has("required") else True,
        zenoh_config=_zenoh_file(sec),
    )
    sec.finish()
    if settings.enabled and mode == "client" and not settings.connect:
        raise sec.error("connect", "a client session needs at least one endpoint to connect to")
    return settings


def _key_chunk(sec: Section, name: str) -> str:
    value = sec.string(name)
    if not re.fullmatch(r"[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*", value):
        raise sec.error(name, f"not a valid Zenoh key chunk (letters, digits, '_', '-', '/'), got {shown(value)}")
    return value


def _endpoints(sec: Section, name: str) -> tuple[str, ...]:
    endpoints = sec.string_list(name)
    for endpoint in endpoints:
        problem = endpoint_problem(endpoint, listen=name == "listen")
        if problem is not None:
            raise sec.error(name, f"{problem}: {shown(endpoint)}")
    return endpoints


def _zenoh_file(sec: Section) -> Path | None:
    """`telemetry.zenoh_config`: a Zenoh json5 file, relative to the config file; read (and so checked)
    now, so a bad one stops the start rather than the first publish."""
    if not sec.has("zenoh_config") or sec.raw("zenoh_config") is None:
        return None
    path = Path(sec.string("zenoh_config"))
    if not path.is_absolute():
        path = sec.file.parent / path
    if not path.is_file():
        raise sec.error("zenoh_config", f"{path}: file not found")
    from .telemetry.zenoh_session import read_zenoh_file

    read_zenoh_file(path)
    return path


def _check_command_pair(roles: Mapping[str, RoleSignal], db: cantools.database.can.Database,
                        planner_bus: BusConfig, vehicle_bus: BusConfig, file: Path) -> None:
    """The command out frame is the planner's frame with one signal replaced, so it must be buildable."""
    cmd_in, cmd_out = roles["command_in"], roles["command_out"]
    if planner_bus.same_bus(vehicle_bus) and cmd_in.frame_id == cmd_out.frame_id:
        raise UserError(f"{file}: roles.command_out: on one shared bus ({planner_bus.describe()}) "
                        f"command_in and command_out need distinct frame IDs, both are "
                        f"{cmd_in.message} (0x{cmd_in.frame_id:03X})")
    check_command_copy(db.get_message_by_name(cmd_in.message), db.get_message_by_name(cmd_out.message),
                       cmd_out.signal, where=f"{file}: ")


# ------------------------------------------------------------------------------------------- model


def validate_model_file(path: Path, pinned_sha256: str | None, config_file: Path | None = None) -> ModelConfig:
    """The model section's file, checked and opened once by the predictor (`predictor.open_model`)."""
    from .predictor import open_model  # onnxruntime only when a model is configured

    checked = open_model(path, pinned_sha256=pinned_sha256, config_file=config_file)
    return ModelConfig(path=path, sha256=checked.sha256, pinned=pinned_sha256 is not None,
                       metadata=checked.metadata, session=checked.session)
