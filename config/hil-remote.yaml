# Hardware-in-the-loop emulation: the same set-up as config/gateway.yaml, but the buses are two
# python-can-remote servers on loopback, so the simulator, the daemon and the subscribers run as
# separate processes (README "Hardware-in-the-loop emulation"). Start the servers first:
#   python -m can_remote -i virtual -c planner -H 127.0.0.1 -p 54701
#   python -m can_remote -i virtual -c vehicle -H 127.0.0.1 -p 54702
# (The embedded default this file derives from: simulator on python-can's in-process virtual bus.)
# On a vehicle this file lives at /etc/dbw-gateway/gateway.yaml; see config/vehicle-socketcan.yaml.
# Relative paths are relative to this file. Units are in the key names; the gateway works in SI inside.
schema: 1

buses:
  # Any python-can interface and channel (python-can's own words). The planner sends its steering
  # command on `planner`; the steering ECU and the sensors are on `vehicle`. Give both the same
  # interface+channel for one shared bus; then command_in and command_out must use distinct IDs.
  planner: {interface: remote, channel: "ws://127.0.0.1:54701/"}
  vehicle: {interface: remote, channel: "ws://127.0.0.1:54702/"}

dbc: ../dbc/dbw_steering.dbc

# Role -> DBC message and signal. Other vehicles map their own DBC here.
roles:
  command_in:     {message: SteeringCmd, signal: SCMD}       # planner's command u2 (planner bus)
  command_out:    {message: SteeringCmd, signal: SCMD}       # compensated command u (vehicle bus)
  measured_angle: {message: SteeringReport, signal: ANGLE}
  torque:         {message: SteeringReport, signal: TORQUE}
  speed:          {message: SteeringReport, signal: SPEED}
  override:       {message: SteeringReport, signal: OVERRIDE}
  ecu_enabled:    {message: SteeringReport, signal: ENABLED}
  yaw_rate:       {message: GyroReport, signal: GYRO_YAW}
  roll_rate:      {message: GyroReport, signal: GYRO_ROLL}
  accel_lat:      {message: AccelReport, signal: ACCEL_LAT}
  accel_long:     {message: AccelReport, signal: ACCEL_LONG}
  accel_vert:     {message: AccelReport, signal: ACCEL_VERT}
  wheel_speed_fl: {message: WheelSpeedReport, signal: FL}
  wheel_speed_fr: {message: WheelSpeedReport, signal: FR}
  wheel_speed_rl: {message: WheelSpeedReport, signal: RL}
  wheel_speed_rr: {message: WheelSpeedReport, signal: RR}

model:
  path: ../models/tdnn_default.onnx
  sha256: 72ddeadf9e0b160232955ccb3e588e5768f9762c64aad59000527f1c0e443db9   # pinned; `make model` prints the new one

vehicle:
  wheelbase_m: 2.85     # Lincoln MKZ
  steer_ratio: 14.8     # steering-wheel angle / road-wheel angle

compensator:
  mode: on             # on | shadow | off
  # kp, ki, kd: chosen by `dbw-gateway evaluate tune` on tuning seeds only (docs/evaluation.md)
  kp: 0.7
  ki: 0.0               # 1/s (PI branch, |desired yaw rate| < w0)
  kd: 0.0               # s   (PD branch, |desired yaw rate| > w0)
  period_s: 0.05        # T
  yaw_rate_threshold_deg_s: 2.0   # w0
  gain_schedule_speed_kmh: [15, 25, 30, 40]   # u1 fades in 15→25 km/h, out 30→40 km/h (docs/evaluation.md)
  gain_schedule_accel_m_s2: [0.5, 1.5]        # u1 fades out as |dv/dt| grows 0.5→1.5 m/s² (docs/evaluation.md)

limits:
  max_correction_deg: 60.0          # |u1|, steering-wheel degrees
  max_correction_rate_deg_s: 400.0  # |du1/dt|
  max_command_deg: 470.0            # |u| cap (MKZ steering-wheel range)
  max_lateral_accel_m_s2: 5.0       # correction may not push a_lat (bicycle model) past this
  staleness_s: 0.1                  # command or reports older than this: no output / pass-through

online:
  # Online estimates (status `online`): the actuator delay from the command sent and the measured
  # angle (masked cross-correlation, like openpilot's lagd) and the model's fit (CC, CE) on this car.
  delay_tolerance_s: 0.075  # |online delay - model tau| beyond this: pass-through `delay_mismatch` (1.5 T)
  min_ce: 0.5               # model CE on this car below this: pass-through `fit_low` (explains < half the error)

state:
  path: null           # hardware-in-the-loop bench: memory only

bridge:
  forward: true        # forward every other frame both ways (user space); see `dbw-gateway cangw`

telemetry:
  enabled: true
  vehicle_id: sim
  key_prefix: dbw
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
  connect: []
  multicast_scouting: false
  status_period_s: 1.0
