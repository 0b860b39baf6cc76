"""Parameters of the simulated car, its steering ECU, sensors and planner, each with where it came from.

The vehicle is a Lincoln MKZ built on CommonRoad's BMW 320i set (vehicle 2): what is known about the
MKZ overrides the 320i value, the rest (suspension, tyres) stays CommonRoad's. docs/simulator.md lists
every value with its source. SI units throughout (m, kg, rad, s).
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass, field

G = 9.81  # m/s², the value CommonRoad's models use


@dataclass(frozen=True)
class VehicleParams:
    """One car. The default is the Lincoln MKZ: its figures override CommonRoad vehicle 2 (sources in
    docs/simulator.md). `dbw_gateway.sim.world.vehicle_params` builds the others from CommonRoad's own sets."""

    name: str = "mkz"
    commonroad_set: int = 2                # vehiclemodels.parameters_vehicle<N> the dynamics start from
    commonroad_native: bool = False        # True: use that set unchanged (no MKZ overrides or scaling)
    front_wheel_drive: bool = True         # multi-body model: engine torque to the front axle (T_se = 1)
    wheelbase_m: float = 2.85              # Lincoln MKZ spec sheet (112.2 in)
    mass_kg: float = 1750.0                # 1,700–1,800 kg (MKZ Hybrid curb weight)
    front_axle_share: float = 0.42         # CG→front axle / wheelbase: ~58 % of weight on the front (FWD sedan)
    cg_height_m: float = 0.55              # assumed for a mid-size sedan (320i set: 0.57 m)
    track_m: float = 1.60                  # track ~1.6 m (front 1.60, rear 1.59 on the spec sheet)
    length_m: float = 4.93                 # Lincoln spec sheet (194.1 in)
    width_m: float = 1.86                  # Lincoln spec sheet: 1.86 m without mirrors
    front_overhang_m: float = 1.00         # front axle to bumper (assumed; overhangs sum to 4.93 − 2.85 m)
    rear_overhang_m: float = 1.08          # rear axle to bumper (assumed)
    steer_ratio: float = 14.8              # Lincoln MKZ figure (assumed for the Dataspeed car): steering-wheel angle / road-wheel angle
    sw_angle_max_rad: float = math.radians(470.0)   # ±470° steering-wheel range of the MKZ (Dataspeed kit figure)
    road_angle_max_rad: float = 0.4        # paper IV.B: |δf| < 0.4 rad (minimum turning radius)
    wheel_radius_m: float = 0.344          # CommonRoad vehicle 2 (R_w), close to 235/45 R18's 0.34 m
    drag_area_m2: float = 0.27 * 2.33      # Cd·A: Cd 0.27 (typical of the class), frontal area 2.33 m² (assumed)
    rolling_resistance: float = 0.012      # assumed, passenger-car tyres on asphalt
    air_density_kg_m3: float = 1.2

    @property
    def lf(self) -> float:
        """CG to front axle, m."""
        return self.front_axle_share * self.wheelbase_m

    @property
    def lr(self) -> float:
        """CG to rear axle, m."""
        return self.wheelbase_m - self.lf


@dataclass(frozen=True)
class PositionLoopParams:
    """An angle-controlled steering actuator: PID position loop on a motor with inertia and damping.

    Everything is referred to the steering column (steering-wheel angle θ, rad; column torque, N·m):
    J·θ̈ = T_motor − b·θ̇ − T_friction − T_rack − T_disturbance,
    T_motor = sat(Kp·(β·r − θ) + Ki·∫(r − θ) − Kd·θ̇).
    The gains place the closed-loop poles at a designed pair (ωn, ζ) and a real pole α·ωn (the
    integrator, which removes the steady error of the rack load): Kp = J·ωn²·(1 + 2ζα),
    Kd = J·ωn·(2ζ + α) − b, Ki = J·α·ωn³. The set-point weight β = 1/(1 + 2ζα) puts the reference's zero
    on the real pole, so the response to the target is exactly the second-order one of (ωn, ζ): rise
    time and overshoot follow from them (tested), while load rejection keeps the full stiffness.
    `dbw_gateway.sim.world` holds one set per vehicle and actuator kind, with their reasons.
    """

    inertia_kg_m2: float = 0.10            # steering wheel (≈ 0.035) + motor rotor through the worm gear, at the column
    damping_nm_s_rad: float = 0.3          # viscous damping of motor, gear and column
    natural_freq_hz: float = 2.5           # designed ωn of the reference response
    damping_ratio: float = 0.7             # designed ζ (4.6 % overshoot)
    integral_pole_ratio: float = 1.0       # α: the integrator's closed-loop pole at α·ωn
    torque_max_nm: float = 50.0            # motor torque limit referred to the column
    rate_max_rad_s: float = math.radians(500.0)   # motor speed limit (back-EMF), steering-wheel rate
    friction_nm: float = 0.8               # Coulomb friction of gear and rack, at the column
    trail_m: float = 0.02                  # effective trail (caster + pneumatic, after gear efficiency): aligning moment = trail × F_yf
    disturbance_nm: float = 0.5            # std. dev. of the road/rack disturbance torque on a straight (OU, as the ECU's)
    disturbance_per_lat_accel_nm: float = 0.3   # extra std. dev. per m/s² of |a_y| (load-dependent)
    substeps: int = 5                      # integration sub-steps per plant step (2 ms at dt = 10 ms)

    @property
    def omega_n(self) -> float:
        return 2.0 * math.pi * self.natural_freq_hz

    @property
    def kp(self) -> float:
        return self.inertia_kg_m2 * self.omega_n ** 2 * (1.0 + 2.0 * self.damping_ratio * self.integral_pole_ratio)

    @property
    def kd(self) -> float:
        wn, z, a = self.omega_n, self.damping_ratio, self.integral_pole_ratio
        return max(0.0, self.inertia_kg_m2 * wn * (2.0 * z + a) - self.damping_nm_s_rad)

    @property
    def ki(self) -> float:
        return self.inertia_kg_m2 * self.integral_pole_ratio * self.omega_n ** 3

    @property
    def setpoint_weight(self) -> float:
        return 1.0 / (1.0 + 2.0 * self.damping_ratio * self.integral_pole_ratio)


@dataclass(frozen=True)
class EcuParams:
    """Steering ECU: delay → first-order lag → rate limit → backlash, plus disturbance and sensor noise.

    Tuned so that on the simulator's own logs 1 − RMSE(τ)/RMSE(0) is near the paper's 71.3 % and the
    error on curves exceeds the error on straights (tests/test_sim_ecu.py checks both).
    """

    tau_s: float = 0.20                    # transport delay (paper Fig. 7: 0.2 s)
    lag_s: float = 0.01                    # first-order time constant of the angle loop
    rate_max_rad_s: float = math.radians(500.0)   # default angle-rate limit when SVEL = 0
    backlash_rad: float = math.radians(1.0)       # play between motor and column (dead band width)
    disturbance_rad: float = math.radians(0.8)    # OU disturbance std. dev. on a straight
    disturbance_per_lat_accel: float = 0.02   # extra std. dev. (rad) per m/s² of |a_lat|: rack load
    disturbance_tc_s: float = 0.10         # correlation time of the disturbance
    noise_rad: float = math.radians(0.3)   # white sensor noise std. dev. (then quantised 0.1° by the DBC)
    timeout_s: float = 0.10                # Dataspeed: no fresh command for 100 ms → disengage
    counter_stall_frames: int = 2          # same COUNT this many frames in a row → stalled → disengage
    torque_per_lat_accel: float = 0.7      # N·m of column torque per m/s² of lateral acceleration
    torque_damping: float = 0.05           # N·m per rad/s of steering-wheel rate
    torque_noise_nm: float = 0.05          # column-torque sensor noise std. dev.
    torque_max_nm: float = 7.9             # DBC range of TORQUE (int8, 0.0625 N·m)
    actuator: str = "delay"                # "delay" (lag + rate limit + backlash) or "eps"/"hydraulic" (position loop)
    position_loop: PositionLoopParams = field(default_factory=PositionLoopParams)   # used unless "delay"


@dataclass(frozen=True)
class SensorParams:
    """Report rates (Dataspeed kit) and sensor noise of the IMU."""

    steering_period_s: float = 0.02        # SteeringReport 50 Hz (Dataspeed kit)
    wheel_period_s: float = 0.02           # WheelSpeedReport 50 Hz
    accel_period_s: float = 0.02           # AccelReport 50 Hz
    gyro_period_s: float = 0.01            # GyroReport 100 Hz
    accel_noise_m_s2: float = 0.05         # IMU accel noise std. dev. (consumer MEMS class)
    gyro_noise_rad_s: float = 0.002        # IMU gyro noise std. dev.


@dataclass(frozen=True)
class PlannerParams:
    """Pure pursuit with speed-dependent look-ahead ld = ld0 + k·v, delay-naive by design."""

    period_s: float = 0.05                 # T of the paper
    lookahead_base_m: float = 3.0          # ld0
    lookahead_gain_s: float = 0.45         # k: larger = better damped, smaller = lightly damped
    svel_deg_s: float = 0.0                # SVEL sent with the command (0 = ECU default)
    kind: str = "pure_pursuit"             # "pure_pursuit" or "stanley"
    stanley_gain: float = 1.0              # Stanley k (1/s) in δ = ψe + atan(k·e / (k_soft + v))
    stanley_softening_m_s: float = 1.0     # k_soft: keeps the cross-track term finite at low speed
    stanley_yaw_damping_s: float = 0.3     # k_d,yaw of Hoffmann et al. 2007: − k·(r − v·κ_path), rad per rad/s
    #   (without it no Stanley gain completes the DLC with the eps/hydraulic actuators at τ = 0.2 s)
    publish_lateral_error: bool = False    # also send PlannerStatus (own lateral and heading error)


@dataclass(frozen=True)
class SpeedControlParams:
    """PI speed controller standing in for the longitudinal DBW (throttle/brake) loop."""

    kp: float = 1.2                        # 1/s
    ki: float = 0.3                        # 1/s²
    accel_max_m_s2: float = 3.0
    decel_max_m_s2: float = 6.0


@dataclass(frozen=True)
class SimParams:
    """Everything the plant needs; one object so a run is reproducible from it and a seed."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    ecu: EcuParams = field(default_factory=EcuParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    planner: PlannerParams = field(default_factory=PlannerParams)
    speed: SpeedControlParams = field(default_factory=SpeedControlParams)


def commonroad_set(number: int):
    """A fresh copy of CommonRoad's parameter set `number` (1 Ford Escort, 2 BMW 320i, 3 VW Vanagon)."""
    return copy.deepcopy(_commonroad_pristine(number))


@functools.cache
def _commonroad_pristine(number: int):
    """The library's set, built once per process and never handed out. vehiclemodels reads it from
    its YAML through OmegaConf, 35 ms a call (100 ms the first), a tenth of a 24 s DLC's lockstep run,
    paid by every run of a campaign; a deep copy of it takes 0.1 ms."""
    from vehiclemodels import parameters_vehicle1, parameters_vehicle2, parameters_vehicle3

    builders = {1: parameters_vehicle1.parameters_vehicle1, 2: parameters_vehicle2.parameters_vehicle2,
                3: parameters_vehicle3.parameters_vehicle3}
    try:
        return builders[number]()
    except KeyError:
        raise ValueError(f"CommonRoad parameter set {number} unknown (known: 1, 2, 3)") from None


def commonroad_parameters(vehicle: VehicleParams):
    """CommonRoad `VehicleParameters` for `vehicle`.

    A native vehicle (Escort, 320i, Vanagon) is its CommonRoad set unchanged except the steering
    constraints. The MKZ is vehicle 2 (BMW 320i) with the MKZ values applied: inertias scale with
    mass (and yaw inertia with wheelbase²) from the 320i, so the radius of gyration stays that of a
    mid-size sedan. The steering-rate constraint is opened up because the ECU model owns rate
    limiting; the angle constraint is the vehicle's road-wheel bound (MKZ: the paper's |δf| < 0.4 rad).
    """
    p = commonroad_set(vehicle.commonroad_set)
    p.T_se = 1.0 if vehicle.front_wheel_drive else 0.0
    if vehicle.commonroad_native:
        return _open_steering(p, vehicle)
    mass_scale = vehicle.mass_kg / p.m
    length_scale = vehicle.wheelbase_m / (p.a + p.b)
    p.l = vehicle.length_m
    p.w = vehicle.width_m
    p.m = vehicle.mass_kg
    p.m_s = p.m_s * mass_scale
    p.m_uf = p.m_uf * mass_scale
    p.m_ur = p.m_ur * mass_scale
    p.a = vehicle.lf
    p.b = vehicle.lr
    p.I_z = p.I_z * mass_scale * length_scale ** 2
    p.I_Phi_s = p.I_Phi_s * mass_scale
    p.I_y_s = p.I_y_s * mass_scale * length_scale ** 2
    p.T_f = vehicle.track_m
    p.T_r = vehicle.track_m
    p.h_s = vehicle.cg_height_m + 0.04      # sprung-mass CG sits slightly above the total CG (as in 320i)
    p.h_cg = vehicle.cg_height_m
    # suspension rates scale with the mass they carry so ride frequency stays the 320i's
    p.K_sf = p.K_sf * mass_scale
    p.K_sdf = p.K_sdf * mass_scale
    p.K_sr = p.K_sr * mass_scale
    p.K_sdr = p.K_sdr * mass_scale
    p.K_tsf = p.K_tsf * mass_scale
    p.K_tsr = p.K_tsr * mass_scale
    p.K_zt = p.K_zt * mass_scale
    p.K_ras = p.K_ras * mass_scale
    # K_rad (pin-joint damping) stays the 320i's: scaled up it makes the MB model too stiff for RK4 at 10 ms
    p.R_w = vehicle.wheel_radius_m
    return _open_steering(p, vehicle)


def _open_steering(p, vehicle: VehicleParams):
    p.steering.max = vehicle.road_angle_max_rad
    p.steering.min = -vehicle.road_angle_max_rad
    p.steering.v_max = 50.0                 # rad/s: the ECU model limits the rate, not CommonRoad
    p.steering.v_min = -50.0
    return p
