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
# A plant parameter changed at run time stays within these factors of its start value (a
# received value outside, e.g. from a corrupt or hostile frame, is refused).
PARAM_RANGE = (1e-3, 1e3)
# Sensor faults (DBC Param_Id 64..72), set at run time like any bench parameter.
SENSOR_FAULTS = {64: "ia_offset", 65: "ia_gain", 66: "ib_offset", 67: "ib_gain", 68: "ia_drift",
                 69: "ib_drift", 70: "enc_line_loss", 71: "enc_glitch_rate", 72: "torque_dropout"}


@dataclass
class SensorFaults:
    """Faults of the bench's sensors, on top of their nominal gains and offsets.

    - current sensors: an extra offset (A) that also drifts at ``*_drift`` A/s from the time
      the drift is set, and a gain factor (a Hall sensor's offset and gain drift);
    - encoder line loss: one channel of the quadrature pair is lost, so the decoder sees the
      other channel's edges alone and the up/down counter stops moving (it freezes at the
      count of the moment of the loss; restored, it goes on from there, the motion missed);
    - encoder noise: spurious edges, a Poisson process of ``enc_glitch_rate`` per second, each
      adding +-1 count that stays in the counter (the counter cannot tell them from real edges);
    - torque-sensor dropout: its output falls to 0 V.
    """

    ia_offset: float = 0.0
    ia_gain: float = 1.0
    ib_offset: float = 0.0
    ib_gain: float = 1.0
    ia_drift: float = 0.0
    ib_drift: float = 0.0
    enc_line_loss: bool = False
    enc_glitch_rate: float = 0.0
    torque_dropout: bool = False

    @property
    def active(self) -> bool:
        return self != SensorFaults()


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
        self.faults = SensorFaults()
        self._faulted = False
        self._fault_rng = random.Random(rng.getrandbits(64))
        self._enc_frozen = 0
        self._enc_glitches = 0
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
        if self._faulted:
            return self._faulty_sample(i_a, i_b)
        return (self.sensor_a.measure(i_a), self.sensor_b.measure(i_b),
                self.encoder.count(m.theta_m),
                self.torque_sensor.measure(self.brake_torque(), m.theta_m),
                self.vdc_sensor.measure(self.inverter.u_dc))

    def _faulty_sample(self, i_a: float, i_b: float) -> tuple[int, int, int, int, int]:
        f, m, T_s = self.faults, self.motor, self.cfg.T_s
        if f.ia_drift:
            f.ia_offset += f.ia_drift * T_s
        if f.ib_drift:
            f.ib_offset += f.ib_drift * T_s
        enc = self.encoder
        if f.enc_line_loss:
            count = self._enc_frozen
        else:
            if f.enc_glitch_rate > 0.0 and self._fault_rng.random() < f.enc_glitch_rate * T_s:
                self._enc_glitches += 1 if self._fault_rng.random() < 0.5 else -1
            count = (enc.count(m.theta_m) + self._enc_glitches) & enc._mask
            self._enc_frozen = count
        ts = self.torque_sensor
        torque = (ts.adc.to_counts(0.0) if f.torque_dropout
                  else ts.measure(self.brake_torque(), m.theta_m))
        return (self.sensor_a.measure(f.ia_gain * i_a + f.ia_offset),
                self.sensor_b.measure(f.ib_gain * i_b + f.ib_offset),
                count, torque, self.vdc_sensor.measure(self.inverter.u_dc))

    def set_fault(self, name: str, value: float) -> None:
        """Set one sensor fault (names of :class:`SensorFaults`)."""
        f = self.faults
        if not self._faulted:   # the encoder count of the last healthy sample
            enc = self.encoder
            self._enc_frozen = enc.count(self.motor.theta_m)
        if name == "enc_line_loss" and f.enc_line_loss and value == 0.0:
            # Restored: the counter goes on from where it froze; the motion it missed is lost.
            self._enc_glitches = self._enc_frozen - self.encoder.count(self.motor.theta_m)
        if name in ("enc_line_loss", "torque_dropout"):
            setattr(f, name, value != 0.0)
        elif name.endswith("_gain") and not value > 0.0:
            raise ValueError(f"fault.{name} must be > 0, got {value}")
        elif name == "enc_glitch_rate" and value < 0.0:
            raise ValueError(f"fault.{name} must be >= 0, got {value}")
        else:
            setattr(f, name, float(value))
        self._faulted = f.active or self._enc_glitches != 0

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
        """Runtime parameter change of the plant (motor.*, inverter.u_dc, fault.*)."""
        if param_id in SENSOR_FAULTS:
            if not math.isfinite(value):
                return False
            try:
                self.set_fault(SENSOR_FAULTS[param_id], value)
            except ValueError:
                return False
            return True
        name = BENCH_PARAMS.get(param_id)
        if name is None or not math.isfinite(value):
            return False
        nominal = self.cfg.u_dc if name == "u_dc" else getattr(self.cfg.motor, name)
        if not (PARAM_RANGE[0] * nominal <= value <= PARAM_RANGE[1] * nominal) and not (
                name == "F" and value >= 0.0 and value <= max(nominal, 1e-6) * PARAM_RANGE[1]):
            return False    # a value the plant cannot be integrated with: refused, counted by the node
        if name == "u_dc":
            self.inverter.u_dc = value
        else:
            self.params = replace(self.params, **{name: value})
            self.motor.set_params(self.params)
        return True

