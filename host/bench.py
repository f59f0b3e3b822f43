"""The test bench as one plant object: motor, inverter, powder brake, encoder and sensors.

A plain algorithm (no I/O, no clock): ``sample()`` reads the sensors at t_k, ``advance()``
integrates the plant over [t_k, t_k+1] with the duties then applied. The node
(:mod:`host.bench_node`) wraps it with the bus and the one-period computation delay.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field, replace

from host.encoder import QuadratureEncoder
from host.inverter import AveragedInverter
from host.motor import InductionMotor
from host.motor_params import MotorParams
from host.powder_brake import PowderBrake
from host.sensors import AdcSpec, DcLinkSensor, HallCurrentSensor, TorqueSensor

_SQRT3_2 = 0.8660254037844386
LOAD_MODELS = ("brake", "active")


@dataclass(frozen=True)
class BrakeSpec:
    """Powder-brake figures (datasheet-like, 7.5 N m class)."""

    T_max: float = 7.5
    tau_coil: float = 0.06
    tau_torque: float = 0.14
    T_drag: float = 0.04


@dataclass(frozen=True)
class SensorSpec:
    """The bench's sensors: true gains and offsets (the target has its own calibration)."""

    current_gain: float = 1.0        # V/A
    current_offset: float = 0.0      # V
    current_noise: float = 0.0       # A rms
    torque_gain: float = 1.0         # V/(N m)
    torque_offset: float = 0.0
    torque_noise: float = 0.0        # N m rms
    torque_ripple: float = 0.0       # N m, once per revolution
    vdc_gain: float = 0.01           # V/V
    vdc_noise: float = 0.0           # V rms
    encoder_lines: int = 2048


@dataclass(frozen=True)
class BenchConfig:
    motor: MotorParams
    T_s: float
    u_dc: float = 620.0
    n_sub: int = 1
    load_model: str = "brake"        # "brake": powder brake; "active": ideal torque source
    brake: BrakeSpec = field(default_factory=BrakeSpec)
    sensors: SensorSpec = field(default_factory=SensorSpec)
    adc: AdcSpec = field(default_factory=AdcSpec)
    encoder_counter_bits: int = 24
    seed: int = 0


BENCH_PARAMS = {1: "R_s", 2: "R_R", 3: "L_M", 4: "L_sigma", 5: "J", 6: "F", 7: "u_dc"}


class Bench:
    """Motor + averaged inverter + powder brake (or ideal load) + encoder + sensors."""

    def __init__(self, cfg: BenchConfig) -> None:
        if cfg.load_model not in LOAD_MODELS:
            raise ValueError(f"load_model must be one of {LOAD_MODELS}, not {cfg.load_model!r}")
        self.cfg = cfg
        self.params = cfg.motor
        self.motor = InductionMotor(cfg.motor, cfg.T_s, cfg.n_sub)
        self.inverter = AveragedInverter(cfg.u_dc)
        b = cfg.brake
        self.brake = PowderBrake(cfg.T_s, b.T_max, b.tau_coil, b.tau_torque, b.T_drag)
        self.active_load = cfg.load_model == "active"
        s = cfg.sensors
        rng = random.Random(cfg.seed)
        # Separate, seeded streams per sensor so that one sensor's noise setting does not
        # change another's sequence.
        r_a, r_b, r_t, r_v = (random.Random(rng.getrandbits(64)) for _ in range(4))
        self.sensor_a = HallCurrentSensor(s.current_gain, s.current_offset, s.current_noise, r_a, cfg.adc)
        self.sensor_b = HallCurrentSensor(s.current_gain, s.current_offset, s.current_noise, r_b, cfg.adc)
        self.torque_sensor = TorqueSensor(s.torque_gain, s.torque_offset, s.torque_noise,
                                          s.torque_ripple, r_t, cfg.adc)
        self.vdc_sensor = DcLinkSensor(s.vdc_gain, 0.0, s.vdc_noise, r_v, cfg.adc)
        self.encoder = QuadratureEncoder(s.encoder_lines, cfg.encoder_counter_bits)
        self.T_L = 0.0          # active load command (N m)
        self.T_c = 0.0 if self.active_load else self.brake.T_c
        self.u_s = 0j

    # -- sensors at t_k --------------------------------------------------------------------
    def sample(self) -> tuple[int, int, int, int, int]:
        """ADC counts of i_a, i_b, encoder counter, torque sensor, DC link at t_k."""
        m = self.motor
        i = m.i_s
        i_a = i.real
        i_b = -0.5 * i.real + _SQRT3_2 * i.imag
        return (self.sensor_a.measure(i_a), self.sensor_b.measure(i_b),
                self.encoder.count(m.theta_m),
                self.torque_sensor.measure(self.brake_torque(), m.theta_m),
                self.vdc_sensor.measure(self.inverter.u_dc))

    def brake_torque(self) -> float:
        """Torque the brake exerts on the shaft now (sign: opposing positive rotation)."""
        return self.motor.coulomb_torque(self.T_L, self.T_c)

    def truth(self) -> tuple[float, float, float, float, float, float, float, float, float, float]:
        """(w_m, theta_m mod 2 pi, T_e, T_load, psi_a, psi_b, i_a, i_b, u_a, u_b) at t_k."""
        m = self.motor
        return (m.w_m, m.theta_m % (2.0 * math.pi), m.T_e, self.T_L + self.brake_torque(),
                m.psi_R.real, m.psi_R.imag, m.i_s.real, m.i_s.imag, self.u_s.real, self.u_s.imag)

    # -- plant over [t_k, t_k+1] -----------------------------------------------------------
    def advance(self, d_a: float, d_b: float, d_c: float, enable: int, brake_cmd: float) -> None:
        # With the ideal (active) load the brake is not mounted: no brake torque, no drag.
        self.T_c = 0.0 if self.active_load else self.brake.step(brake_cmd)
        if enable:
            self.u_s = self.inverter.voltage(d_a, d_b, d_c)
            self.motor.step(self.u_s, self.T_L, self.T_c)
        else:
            self.u_s = 0j
            self.motor.step_open(self.T_L, self.T_c)

    def set_active_load(self, T_L: float) -> None:
        if self.active_load:
            self.T_L = T_L

    def set_param(self, param_id: int, value: float) -> bool:
        """Runtime parameter change of the plant (motor.* or inverter.u_dc)."""
        name = BENCH_PARAMS.get(param_id)
        if name is None or not math.isfinite(value):
            return False
        if name == "u_dc":
            self.inverter.u_dc = value
        else:
            self.params = replace(self.params, **{name: value})
            self.motor.set_params(self.params)
        return True

