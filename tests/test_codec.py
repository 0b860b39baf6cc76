"""RoleCodec against the project DBC: role validation, SI conversion, bit-exact copy of the planner's frame."""

from __future__ import annotations

import math

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbw_gateway.codec import FrameError, RoleCodec, fit_payload, used_length
from dbw_gateway.errors import UserError

DEG = math.pi / 180.0

ROLES = {
    "command_in": ("SteeringCmd", "SCMD"),
    "command_out": ("SteeringCmd", "SCMD"),
    "measured_angle": ("SteeringReport", "ANGLE"),
    "torque": ("SteeringReport", "TORQUE"),
    "speed": ("SteeringReport", "SPEED"),
    "override": ("SteeringReport", "OVERRIDE"),
    "ecu_enabled": ("SteeringReport", "ENABLED"),
    "yaw_rate": ("GyroReport", "GYRO_YAW"),
    "accel_lat": ("AccelReport", "ACCEL_LAT"),
    "wheel_speed_fl": ("WheelSpeedReport", "FL"),
}

CMD_SIGNALS = {"SCMD": 12.3, "EN": 1, "CLEAR": 1, "IGNORE": 0, "QUIET": 1, "CMD_TYPE": 0, "SVEL": 120, "COUNT": 77}


@pytest.fixture(scope="module")
def db(dbc_path) -> cantools.database.can.Database:
    return cantools.database.load_file(str(dbc_path), strict=True)


@pytest.fixture(scope="module")
def codec(db) -> RoleCodec:
    return RoleCodec(db, ROLES)


def report_frame(db, **overrides) -> bytes:
    values = {"ANGLE": -45.6, "CMD": 0.0, "TMODE": 0, "SPEED": 36.0, "TORQUE": 1.25, "ENABLED": 1,
              "OVERRIDE": 0, "FLTPWR": 0, "FLTWDC": 0, "FLTBUS1": 0, "FLTBUS2": 0, "FLTCAL": 0, "TMOUT": 0}
    values.update(overrides)
    return db.get_message_by_name("SteeringReport").encode(values)


def test_ids_and_report_ids(codec):
    assert codec.command_in_id == 0x064 and codec.command_out_id == 0x064
    assert codec.report_ids == frozenset({0x065, 0x06A, 0x06B, 0x06C})
    assert codec.roles == tuple(ROLES)


def test_report_decodes_to_si(codec, db):
    values = codec.decode_report(0x065, report_frame(db))
    assert values == {
        "measured_angle": pytest.approx(-45.6 * DEG, abs=1e-12),
        "torque": pytest.approx(1.25),
        "speed": pytest.approx(10.0, abs=1e-12),       # 36 km/h
        "override": 0.0,
        "ecu_enabled": 1.0,
    }
    gyro = db.get_message_by_name("GyroReport").encode({"GYRO_ROLL": 0.0, "GYRO_YAW": 0.1234})
    assert codec.decode_report(0x06C, gyro) == {"yaw_rate": pytest.approx(0.1234, abs=1e-4)}


def test_report_errors_are_frame_errors(codec, db):
    with pytest.raises(FrameError) as info:
        codec.decode_report(0x065, report_frame(db)[:7])
    assert info.value.reason == "dlc" and info.value.frame_id == 0x065
    # a longer frame carries every signal: its extra bytes are ignored (the kit's drivers: dlc >= sizeof)
    assert codec.decode_report(0x065, report_frame(db) + b"\x00") == codec.decode_report(0x065, report_frame(db))
    with pytest.raises(FrameError) as info:
        codec.decode_report(0x123, bytes(8))
    assert info.value.reason == "unknown_id"
    with pytest.raises(FrameError) as info:
        codec.decode_report(0x064, bytes(8))   # the command is not a report
    assert info.value.reason == "unknown_id"


def test_command_decode(codec, db):
    frame = db.get_message_by_name("SteeringCmd").encode(CMD_SIGNALS)
    cmd = codec.decode_command(frame)
    assert cmd.u2 == pytest.approx(12.3 * DEG, abs=1e-12)
    assert cmd.enabled is True
    assert cmd.signals["COUNT"] == 77 and cmd.signals["SVEL"] == 120
    off = codec.decode_command(db.get_message_by_name("SteeringCmd").encode({**CMD_SIGNALS, "EN": 0}))
    assert off.enabled is False
    with pytest.raises(FrameError) as info:
        codec.decode_command(frame[:6])
    assert info.value.reason == "dlc" and info.value.frame_id == 0x064


def test_encode_replaces_only_the_command_signal(codec, db):
    msg = db.get_message_by_name("SteeringCmd")
    cmd = codec.decode_command(msg.encode(CMD_SIGNALS))
    out = codec.encode_command(20.0 * DEG, cmd)
    decoded = msg.decode(out, decode_choices=False)
    assert decoded == {**CMD_SIGNALS, "SCMD": pytest.approx(20.0)}
    # same u as the planner's → the very same bytes
    assert codec.encode_command(cmd.u2, cmd) == msg.encode(CMD_SIGNALS)


@settings(max_examples=300, deadline=None)
@given(scmd=st.integers(-5000, 5000), bits=st.integers(0, 31), svel=st.integers(0, 255),
       count=st.integers(0, 255))
def test_property_passthrough_is_bit_exact(codec, db, scmd, bits, svel, count):
    msg = db.get_message_by_name("SteeringCmd")
    raw = {"SCMD": scmd, "EN": bits & 1, "CLEAR": (bits >> 1) & 1, "IGNORE": (bits >> 2) & 1,
           "QUIET": (bits >> 3) & 1, "CMD_TYPE": (bits >> 4) & 1, "SVEL": svel, "COUNT": count}
    frame = msg.encode(raw, scaling=False, strict=False)   # SVEL up to raw 255, past the DBC's 500 deg/s
    cmd = codec.decode_command(frame)
    assert codec.encode_command(cmd.u2, cmd) == frame


def test_encode_out_of_range_is_a_frame_error(codec, db):
    msg = db.get_message_by_name("SteeringCmd")
    cmd = codec.decode_command(msg.encode(CMD_SIGNALS))
    low, high = codec.signal_range_si()
    assert high == pytest.approx(500 * DEG) and low == pytest.approx(-500 * DEG)
    codec.encode_command(high, cmd)                      # at the limit: fine
    for bad in (high + 0.2 * DEG, low - 0.2 * DEG, math.nan, math.inf):
        with pytest.raises(FrameError) as info:
            codec.encode_command(bad, cmd)
        assert info.value.reason == "range" and info.value.frame_id == 0x064


def test_copied_signal_past_its_dbc_range_is_copied_as_sent(codec, db):
    # SVEL raw 255 = 510 deg/s fits the 8 bits but exceeds the DBC maximum 500: a valid planner
    # value, copied bit-exactly (issue 14: it used to drop the whole command).
    msg = db.get_message_by_name("SteeringCmd")
    frame = msg.encode({**CMD_SIGNALS, "SVEL": 255}, scaling=False, strict=False)
    cmd = codec.decode_command(frame)
    assert codec.encode_command(cmd.u2, cmd) == frame
    out = codec.encode_command(cmd.u2 + 1.0 * DEG, cmd)
    assert msg.decode(out, decode_choices=False, scaling=False)["SVEL"] == 255


def test_shared_bus_pair_copies_same_named_signals(db):
    roles = {**ROLES, "command_in": ("SteeringCmdPlanner", "SCMD")}
    codec = RoleCodec(db, roles)
    assert codec.command_in_id == 0x164 and codec.command_out_id == 0x064
    frame = db.get_message_by_name("SteeringCmdPlanner").encode(CMD_SIGNALS)
    cmd = codec.decode_command(frame)
    out = codec.encode_command(-3.0 * DEG, cmd)
    decoded = db.get_message_by_name("SteeringCmd").decode(out, decode_choices=False)
    assert decoded == {**CMD_SIGNALS, "SCMD": pytest.approx(-3.0)}


@pytest.mark.parametrize("role,entry,needle", [
    ("measured_angle", ("NoSuchMessage", "ANGLE"), "roles.measured_angle: message 'NoSuchMessage'"),
    ("speed", ("SteeringReport", "NOPE"), "roles.speed: signal 'NOPE'"),
])
def test_bad_role_names_the_role(db, role, entry, needle):
    with pytest.raises(UserError) as info:
        RoleCodec(db, {**ROLES, role: entry})
    assert needle in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_required_role(db):
    roles = {k: v for k, v in ROLES.items() if k != "speed"}
    with pytest.raises(UserError, match=r"roles\.speed: required role missing"):
        RoleCodec(db, roles)


def test_unconvertible_unit_names_the_role(db):
    # SVEL is deg/s (fine); COUNT has no unit (factor 1); a role on a signal with an unknown unit fails.
    dbc = db.as_dbc_string().replace('SG_ TORQUE : 48|8@1- (0.0625,0) [-8|7.9375] "Nm"',
                                     'SG_ TORQUE : 48|8@1- (0.0625,0) [-8|7.9375] "furlong"')
    other = cantools.database.load_string(dbc, database_format="dbc", strict=True)
    with pytest.raises(UserError, match=r"roles\.torque"):
        RoleCodec(other, ROLES)


def test_command_out_signal_the_planner_does_not_send(db):
    # command_in = SteeringReport would not carry EN/COUNT/...: the planner's bits cannot be copied
    roles = {**ROLES, "command_in": ("SteeringReport", "CMD")}
    with pytest.raises(UserError, match=r"roles\.command_out: SteeringCmd has signal\(s\)"):
        RoleCodec(db, roles, enable_signal=None)


def test_enable_signal_must_exist(db):
    with pytest.raises(UserError, match=r"roles\.command_in: .*enable signal 'ARM'"):
        RoleCodec(db, ROLES, enable_signal="ARM")
    codec = RoleCodec(db, ROLES, enable_signal=None)
    cmd = codec.decode_command(db.get_message_by_name("SteeringCmd").encode({**CMD_SIGNALS, "EN": 0}))
    assert cmd.enabled is True


def test_any_eight_bytes_decode_and_other_lengths_are_dlc_errors(codec):
    # every 8-byte payload is a valid SteeringCmd layout (all bits belong to some signal or padding)
    cmd = codec.decode_command(b"\xff" * 8)
    assert cmd.u2 == pytest.approx(-0.1 * DEG) and cmd.signals["COUNT"] == 255
    for data in (b"", b"\x00" * 7, b"\x00" * 9):
        with pytest.raises(FrameError) as info:
            codec.decode_command(data)
        assert info.value.reason == "dlc"


def test_roles_inside_the_command_frame_travel_with_the_command(db, dbc_path):
    # A planner that also sends its desired yaw rate in its own command frame (shared-bus pair).
    dbc = dbc_path.read_text().replace(
        'BO_ 356 SteeringCmdPlanner: 8 PLANNER\n',
        'BO_ 356 SteeringCmdPlanner: 8 PLANNER\n SG_ DYAW : 32|16@1- (0.001,0) [-10|10] "rad/s" GATEWAY\n')
    other = cantools.database.load_string(dbc, database_format="dbc", strict=True)
    roles = {**ROLES, "command_in": ("SteeringCmdPlanner", "SCMD"),
             "desired_yaw_rate": ("SteeringCmdPlanner", "DYAW")}
    codec = RoleCodec(other, roles)
    assert 0x164 not in codec.report_ids
    frame = other.get_message_by_name("SteeringCmdPlanner").encode({**CMD_SIGNALS, "DYAW": -0.25})
    cmd = codec.decode_command(frame)
    assert cmd.roles == {"desired_yaw_rate": pytest.approx(-0.25)}
    out = other.get_message_by_name("SteeringCmd").decode(codec.encode_command(cmd.u2, cmd),
                                                          decode_choices=False)
    assert out == {**CMD_SIGNALS, "SCMD": pytest.approx(12.3)}
    # without such roles the command carries an empty mapping
    assert RoleCodec(db, ROLES).decode_command(db.get_message_by_name("SteeringCmd").encode(CMD_SIGNALS)).roles == {}


def full_encode(codec: RoleCodec, u: float, cmd) -> bytes:
    """Reference: the plain cantools encode of every signal (the slow path)."""
    return codec._encode_full(u, {name: cmd.signals[name] for name in codec._copy_names})


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8), u_deg=st.floats(-500.0, 500.0),
       planner_msg=st.sampled_from(["SteeringCmd", "SteeringCmdPlanner"]))
def test_property_splice_equals_full_cantools_encode(db, payload, u_deg, planner_msg):
    codec = RoleCodec(db, {**ROLES, "command_in": (planner_msg, "SCMD")})
    assert codec._splice
    cmd = codec.decode_command(payload)
    try:
        fast = codec.encode_command(u_deg * DEG, cmd)
    except FrameError as exc:                       # only u itself can be out of range
        assert exc.reason == "range" and "SCMD" in str(exc)
        # the reference refuses the same frame: cantools' own strict encode of the same signals
        signals = {name: cmd.signals[name] for name in codec._copy_names}
        with pytest.raises(cantools.database.EncodeError):
            db.get_message_by_name("SteeringCmd").encode({**signals, "SCMD": u_deg}, strict=True)
        return
    assert fast == full_encode(codec, u_deg * DEG, cmd)
    decoded = db.get_message_by_name("SteeringCmd").decode(fast, decode_choices=False)
    assert decoded["SCMD"] == pytest.approx(u_deg, abs=0.05 + 1e-9)
    for name in codec._copy_names:
        assert decoded[name] == cmd.signals[name]


def test_different_layout_falls_back_to_the_full_encode(dbc_path):
    # the planner's SVEL has another scale: values are copied, not bits
    dbc = dbc_path.read_text().replace(
        'BO_ 356 SteeringCmdPlanner: 8 PLANNER\n SG_ SCMD : 0|16@1- (0.1,0) [-500|500] "deg" GATEWAY\n'
        ' SG_ EN : 16|1@1+ (1,0) [0|1] "" GATEWAY\n SG_ CLEAR : 17|1@1+ (1,0) [0|1] "" GATEWAY\n'
        ' SG_ IGNORE : 18|1@1+ (1,0) [0|1] "" GATEWAY\n SG_ QUIET : 20|1@1+ (1,0) [0|1] "" GATEWAY\n'
        ' SG_ CMD_TYPE : 23|1@1+ (1,0) [0|1] "" GATEWAY\n SG_ SVEL : 24|8@1+ (2,0)',
        'BO_ 356 SteeringCmdPlanner: 8 PLANNER\n SG_ SCMD : 0|16@1- (0.1,0) [-500|500] "deg" GATEWAY\n'
        ' SG_ EN : 16|1@1+ (1,0) [0|1] "" GATEWAY\n SG_ CLEAR : 17|1@1+ (1,0) [0|1] "" GATEWAY\n'
        ' SG_ IGNORE : 18|1@1+ (1,0) [0|1] "" GATEWAY\n SG_ QUIET : 20|1@1+ (1,0) [0|1] "" GATEWAY\n'
        ' SG_ CMD_TYPE : 23|1@1+ (1,0) [0|1] "" GATEWAY\n SG_ SVEL : 24|8@1+ (4,0)')
    assert "(4,0)" in dbc
    other = cantools.database.load_string(dbc, database_format="dbc", strict=True)
    codec = RoleCodec(other, {**ROLES, "command_in": ("SteeringCmdPlanner", "SCMD")})
    assert not codec._splice
    frame = other.get_message_by_name("SteeringCmdPlanner").encode({**CMD_SIGNALS, "SVEL": 120})
    out = codec.encode_command(1.0 * DEG, codec.decode_command(frame))
    decoded = other.get_message_by_name("SteeringCmd").decode(out, decode_choices=False)
    assert decoded == {**CMD_SIGNALS, "SVEL": 120, "SCMD": pytest.approx(1.0)}


def test_unused_bits_of_the_planner_frame_are_not_copied(codec, db):
    # bit 19 and bits 21-22 belong to no signal: like a full re-encode, the output has them clear
    frame = bytearray(db.get_message_by_name("SteeringCmd").encode(CMD_SIGNALS))
    frame[2] |= 0b0110_1000
    out = codec.encode_command(0.0, codec.decode_command(bytes(frame)))
    assert out[2] & 0b0110_1000 == 0


def test_python_can_bytearray_payloads(codec, db):
    # python-can delivers msg.data as a bytearray
    frame = bytearray(db.get_message_by_name("SteeringCmd").encode(CMD_SIGNALS))
    cmd = codec.decode_command(frame)
    assert type(cmd.data) is bytes and cmd.data == bytes(frame)
    assert codec.encode_command(cmd.u2, cmd) == bytes(frame)
    values = codec.decode_report(0x065, bytearray(report_frame(db)))
    assert values["speed"] == pytest.approx(10.0)


def test_used_length_is_the_last_byte_a_signal_occupies(db):
    assert used_length(db.get_message_by_name("SteeringReport")) == 8
    assert used_length(db.get_message_by_name("AccelReport")) == 6      # three int16
    assert used_length(db.get_message_by_name("GyroReport")) == 4       # roll, yaw int16


@pytest.mark.parametrize("extra", [b"", b"\x12\x34", b"\x12\x34\x56\x78"])
def test_kit_imu_frames_of_their_own_length_or_longer_decode(codec, db, extra):
    """The kit sends AccelReport as 6 and GyroReport as 4 bytes (some firmware: 6 with pitch rate);
    8-byte frames of earlier set-ups decode the same way."""
    accel = db.get_message_by_name("AccelReport").encode({"ACCEL_LAT": 1.23, "ACCEL_LONG": -0.5, "ACCEL_VERT": 9.81})
    gyro = db.get_message_by_name("GyroReport").encode({"GYRO_ROLL": 0.01, "GYRO_YAW": -0.2})
    assert len(accel) == 6 and len(gyro) == 4
    assert codec.decode_report(0x06B, accel + extra) == {"accel_lat": pytest.approx(1.23, abs=1e-9)}
    assert codec.decode_report(0x06C, gyro + extra) == {"yaw_rate": pytest.approx(-0.2, abs=1e-4)}


def test_imu_frames_missing_a_signal_byte_are_dlc_errors(codec, db):
    gyro = db.get_message_by_name("GyroReport").encode({"GYRO_ROLL": 0.01, "GYRO_YAW": -0.2})
    accel = db.get_message_by_name("AccelReport").encode({"ACCEL_LAT": 1.0, "ACCEL_LONG": 0.0, "ACCEL_VERT": 9.8})
    for frame_id, data in ((0x06C, gyro[:3]), (0x06B, accel[:5]), (0x06B, b"")):
        with pytest.raises(FrameError) as info:
            codec.decode_report(frame_id, data)
        assert info.value.reason == "dlc" and "signals use" in info.value.detail


def test_fit_payload_pads_cuts_or_refuses():
    assert fit_payload(b"\x01\x02", 4, 2) == b"\x01\x02\x00\x00"
    assert fit_payload(b"\x01\x02\x03\x04\x05", 4, 2) == b"\x01\x02\x03\x04"
    assert fit_payload(b"\x01", 4, 2) is None


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8),
       message=st.sampled_from(["SteeringReport", "GyroReport", "AccelReport", "WheelSpeedReport"]))
def test_property_report_decode_equals_full_cantools_decode(codec, db, payload, message):
    """The per-frame decoder (only the role signals, formats built once) gives what a full
    `Message.decode` of every signal gives for those roles, on any payload."""
    msg = db.get_message_by_name(message)
    payload = payload[:msg.length]
    full = msg.decode(payload, decode_choices=False)
    got = codec.decode_report(msg.frame_id, payload)
    expected = {role: float(full[signal]) * codec_factor(db, role)
                for role, (name, signal) in ROLES.items() if name == message}
    assert got == expected
    assert set(got) == {role for role, (name, _) in ROLES.items() if name == message}


def codec_factor(db, role: str) -> float:
    from dbw_gateway.roles import resolve_role
    message, signal = ROLES[role]
    return resolve_role(db, role, message, signal).si_factor


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_property_command_decode_equals_full_cantools_decode(codec, db, payload):
    assert dict(codec.decode_command(payload).signals) == db.get_message_by_name("SteeringCmd").decode(
        payload, decode_choices=False)


# The compiled decoders and the single-signal encoder against cantools on layouts the project DBC
# does not have: big-endian, offsets, integer scales, choices, IEEE floats, mixed byte orders (which
# keep cantools' generic decode_data).
_LAYOUTS_DBC = '''VERSION ""
BS_:
BU_: A
BO_ 512 Big: 8 A
 SG_ B_ANGLE : 7|16@0- (0.1,-12.5) [-3000|3000] "deg" A
 SG_ B_MODE : 23|4@0+ (1,0) [0|15] "" A
 SG_ B_COUNT : 19|12@0+ (3,7) [0|20000] "" A
 SG_ B_GEAR : 39|3@0+ (1,0) [0|7] "" A
 SG_ B_LEVEL : 47|8@0- (2,1) [-255|257] "" A
BO_ 513 Floats: 8 A
 SG_ F_X : 0|32@1- (1,0) [0|0] "" A
 SG_ F_Y : 32|32@1- (0.5,1) [0|0] "" A
BO_ 514 Mixed: 8 A
 SG_ M_LE : 0|16@1- (0.01,0) [-327.68|327.67] "" A
 SG_ M_BE : 39|16@0- (0.01,0) [-327.68|327.67] "" A
BO_ 515 Little: 6 A
 SG_ L_A : 0|13@1- (0.25,3) [-1024|1024] "" A
 SG_ L_B : 13|11@1+ (5,-2) [0|10235] "" A
 SG_ L_C : 24|24@1- (0.001,0) [-8388.608|8388.607] "" A
VAL_ 512 B_GEAR 0 "P" 1 "R" 2 "N" 3 "D" ;
SIG_VALTYPE_ 513 F_X : 1;
SIG_VALTYPE_ 513 F_Y : 1;
'''


@pytest.fixture(scope="module")
def layouts():
    return cantools.database.load_string(_LAYOUTS_DBC, database_format="dbc", strict=False)


def _exact(values: dict) -> list[tuple[str, str, str]]:
    """A dict as (key, type, repr) in order: equal only for the same floats (sign of zero, NaN)."""
    return [(k, type(v).__name__, repr(v)) for k, v in values.items()]


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8), message=st.sampled_from(["Big", "Floats", "Mixed", "Little"]),
       subset=st.integers(1, 31))
def test_property_compiled_decoder_equals_cantools(layouts, payload, message, subset):
    from dbw_gateway.codec import _compiled_decoder, _direct_decoder
    msg = layouts.get_message_by_name(message)
    payload = payload[:msg.length]
    names = [s.name for k, s in enumerate(msg.signals) if subset >> (k % 5) & 1] or [msg.signals[0].name]
    full = msg.decode(payload, decode_choices=False)
    expected = {s.name: full[s.name] for s in msg.signals if s.name in names}
    assert _exact(_direct_decoder(msg, names)(payload)) == _exact(expected)
    mixed = len({s.byte_order for s in msg.signals if s.name in names}) > 1
    assert (_compiled_decoder(msg, names) is None) == mixed
    keys = {name: (f"role_{name}", 0.5 + k) for k, name in enumerate(reversed(names))}
    roles = _compiled_decoder(msg, keys, keys)
    if roles is not None:
        assert _exact(roles(payload)) == _exact({role: float(expected[name]) * factor
                                                 for name, (role, factor) in keys.items()})


@settings(max_examples=300, deadline=None)
@given(value=st.one_of(st.floats(-3000.0, 3000.0), st.integers(-3000, 3000)),
       signal=st.sampled_from([("Big", "B_ANGLE"), ("Big", "B_LEVEL"), ("Little", "L_A"), ("Little", "L_B"),
                               ("Floats", "F_Y"), ("Mixed", "M_BE")]))
def test_property_signal_encoder_equals_cantools_encode_data(layouts, value, signal):
    from cantools.database.utils import create_encode_decode_formats, encode_data

    from dbw_gateway.codec import _signal_encoder
    msg = layouts.get_message_by_name(signal[0])
    sig = msg.get_signal_by_name(signal[1])
    formats = create_encode_decode_formats([sig], msg.length)
    try:
        expected = encode_data({sig.name: value}, [sig], formats, True)
    except Exception as exc:          # a value the bits cannot hold: the same error from both
        with pytest.raises(type(exc)):
            _signal_encoder(sig, msg.length)(value)
        return
    assert _signal_encoder(sig, msg.length)(value) == expected


def test_the_project_dbc_decodes_on_the_compiled_path(codec):
    """Every report frame and the command take the compiled decoders (the fast path is what runs)."""
    from dbw_gateway.codec import _direct_decoder
    assert all(decoder is not None for decoder in codec._report_roles.values())
    assert codec._decode_in.__name__ == "decode" and "decoder" in codec._decode_in.__code__.co_filename
    assert _direct_decoder.__name__ == "_direct_decoder"
