"""The target's per-sample algorithm: scaling, estimators, state machine, FOC, duties.

A plain object: ``step`` takes the raw numbers of one measurement frame and leaves the
duties and telemetry values in attributes. No I/O, no clock (the node measures time).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from dbc.protocol import RefMode, TargetFault, TargetState
from fastpath import kernel_for
from firmware_model.boards import BoardProfile
from firmware_model.estimators import DETUNABLE, Estimator, build_estimator
from firmware_model.estimators.current_model import CurrentModelObserver
from firmware_model.foc import FieldOrientedController, FocConfig
from firmware_model.ifoc import IndirectOrientation
from firmware_model.inverter_model import InverterModel, compensate_phases
from firmware_model.machine_model import MotorModel
from firmware_model.modulation import duties_to_voltage, svpwm_duties
from firmware_model.protection import Protection, ProtectionConfig
from firmware_model.speed_sensor import EncoderSpeed
from firmware_model.task_timing import TimingHistogram

__all__ = ["FAULT", "FAULT_DC_OVERVOLTAGE", "FAULT_DC_UNDERVOLTAGE", "FAULT_ENCODER", "FAULT_ESTIMATOR_DIVERGED",
           "FAULT_OVERCURRENT", "FAULT_OVERSPEED", "FLUXING", "MODE_FLUX", "MODE_OFF", "MODE_RUN", "OFF", "RUN", "SAFE",
           "TARGET_PARAMS", "ProtectionConfig", "SensorCalibration", "TargetApplication", "TargetConfig"]

_INV_SQRT3 = 0.5773502691896258
_SQRT3_2 = 0.8660254037844386

# Target states, reference modes and fault codes: the DBC's value tables (dbc.protocol).
# Protection trips latch FAULT; communication losses (set by the node) latch SAFE; both hold
# PWM off until ctrl.reset.
OFF, FLUXING, RUN, SAFE, FAULT = (TargetState.OFF, TargetState.FLUXING, TargetState.RUN, TargetState.SAFE,
                                  TargetState.FAULT)
MODE_OFF, MODE_FLUX, MODE_RUN = RefMode.OFF, RefMode.FLUX, RefMode.RUN
FAULT_OVERCURRENT, FAULT_OVERSPEED = TargetFault.OVERCURRENT, TargetFault.OVERSPEED
FAULT_DC_UNDERVOLTAGE, FAULT_DC_OVERVOLTAGE = TargetFault.DC_UNDERVOLTAGE, TargetFault.DC_OVERVOLTAGE
FAULT_ESTIMATOR_DIVERGED, FAULT_ENCODER = TargetFault.ESTIMATOR_DIVERGED, TargetFault.ENCODER

# Runtime-tunable parameters that live on the target (names of the DBC's Param_Id table).
TARGET_PARAMS = ("est.R_s", "est.R_R", "est.L_M", "est.L_sigma", "ctrl.speed_kp", "ctrl.speed_ki",
                 "ctrl.reset")


@dataclass(frozen=True)
class SensorCalibration:
    """The firmware's calibration of the bench's sensors (gain in V per unit, offset in V)."""

    current_gain: float = 1.0      # V/A
    current_offset: float = 0.0
    torque_gain: float = 1.0       # V/(N m)
    torque_offset: float = 0.0
    vdc_gain: float = 0.01         # V/V
    vdc_offset: float = 0.0
    encoder_lines: int = 2048


@dataclass(frozen=True)
class TargetConfig:
    board: BoardProfile
    model: MotorModel
    foc: FocConfig = field(default_factory=FocConfig)
    estimators: tuple[str, ...] = ()
    estimator_options: dict = field(default_factory=dict)
    feedback: str = "encoder"
    calibration: SensorCalibration = field(default_factory=SensorCalibration)
    fluxing_time: float = 0.5      # s, minimum time in FLUXING before the speed loop closes
    flux_ready: float = 0.9        # fraction of the flux reference that ends fluxing
    speed_window: float = 2e-3     # s, encoder difference window
    speed_tau: float = 2e-3        # s, encoder speed low-pass
    orientation: str = "direct"    # "direct": the flux estimate's angle; "indirect": slip angle (IFOC)
    protection: ProtectionConfig = field(default_factory=ProtectionConfig)
    inverter_model: InverterModel = field(default_factory=InverterModel)   # dead-time/drop compensation


class TargetApplication:
    """Field-oriented speed control closed on the encoder or on any estimator."""

    def __init__(self, cfg: TargetConfig) -> None:
        self.cfg = cfg
        self.T_s = T_s = cfg.board.T_s
        self.model = cfg.model
        self._init_scaling(cfg.calibration, cfg.board)
        self.speed = EncoderSpeed(cfg.calibration.encoder_lines, cfg.board.encoder_counter_bits, T_s,
                                  cfg.speed_window, cfg.speed_tau)
        self.flux_observer = CurrentModelObserver(cfg.model, T_s)
        self._init_estimators(cfg)
        self.foc = FieldOrientedController(cfg.model, T_s, cfg.foc)
        if cfg.orientation not in ("direct", "indirect"):
            raise ValueError(f"orientation must be 'direct' or 'indirect', not {cfg.orientation!r}")
        self.ifoc = IndirectOrientation(cfg.model, T_s) if cfg.orientation == "indirect" else None
        self._init_compensation(cfg.inverter_model)
        # Optional task timer injected by the node (the application itself has no clock):
        # per-estimator step times in ns, in bounded memory (a histogram each, not one entry per sample).
        self.clock: Callable[[], int] | None = None
        self.est_times = [TimingHistogram() for _ in self.estimators]
        self.n_flux = round(cfg.fluxing_time / T_s)
        self._init_state()
        self.protection = cfg.protection
        self.guard = Protection(cfg.protection, T_s, self.estimators, self.fb, self.tel1)
        self.divergences = self.guard.divergences        # times each estimator was seen diverged
        self.trips: list[tuple[int, int]] = []           # (sample, fault code)
        self.k = -1                                      # samples stepped - 1

    def _init_scaling(self, cal: SensorCalibration, board: BoardProfile) -> None:
        """Counts to SI units: the ADC's LSB and mid-scale through the sensors' calibration."""
        adc = board.adc
        self._i_k = adc.lsb / cal.current_gain
        self._i_0 = (0.5 * (adc.v_max + adc.v_min) - cal.current_offset) / cal.current_gain
        self._T_k = adc.lsb / cal.torque_gain
        self._T_0 = (0.5 * (adc.v_max + adc.v_min) - cal.torque_offset) / cal.torque_gain
        self._v_k = adc.lsb / cal.vdc_gain
        self._v_0 = (0.5 * (adc.v_max + adc.v_min) - cal.vdc_offset) / cal.vdc_gain

    def _init_estimators(self, cfg: TargetConfig) -> None:
        """The estimator plug-ins, the feedback one and the telemetry slots."""
        self.estimators: list[Estimator] = [self._make(n) for n in cfg.estimators]
        names = [e.name for e in self.estimators]
        if cfg.feedback != "encoder" and cfg.feedback not in names:
            raise ValueError(f"feedback {cfg.feedback!r} is neither 'encoder' nor a running "
                             f"estimator ({', '.join(names) or 'none'})")
        self.fb: Estimator | None = (None if cfg.feedback == "encoder"
                                     else self.estimators[names.index(cfg.feedback)])
        # Telemetry: slot 1 = the feedback estimator (or the first), slot 2 = the next one.
        order = ([self.fb] if self.fb else []) + [e for e in self.estimators if e is not self.fb]
        self.tel1: Estimator = order[0] if order else self.flux_observer
        self.tel2: Estimator | None = order[1] if len(order) > 1 else None

    def _init_compensation(self, inv: InverterModel) -> None:
        """Dead-time and device-drop compensation (firmware_model.inverter_model), precomputed."""
        self._compensate = inv.compensate
        self._inv_prm = inv.params()
        self._inv_measured = inv.polarity == "measured"
        # the duties of sample k apply over [t_k+d, t_k+d+1] (d = output_delay, 1: the papers'): mid-period
        self._adv = (self.cfg.foc.output_delay + 0.5) * self.T_s
        # the three legs as one kernel (compiled with the fast extra), only when compensating
        self._comp_kernel = kernel_for(compensate_phases, "auto")[0] if inv.compensate else compensate_phases
        if inv.compensate:      # compile (or load from the cache) now, not in the loop
            self._comp_kernel(0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 100.0, *self._inv_prm)

    def _init_state(self) -> None:
        """The references, the state machine and the outputs before the first sample."""
        self.mode = MODE_OFF
        self.w_m_ref = 0.0
        self.psi_ref = 0.0
        self.load_cmd = 0.0
        self.state = OFF
        self.fault = 0
        self.k_state = 0
        self.u_next = 0j        # the voltage command of the last sample
        # the commands between it and the one in force over [t_k, t_k+1] (that of k-d)
        self._u_line = [0j] * (self.cfg.foc.output_delay - 1)
        self.d_a = self.d_b = self.d_c = 0.5
        self.enable = 0
        self.brake_cmd = 0.0
        self.i_alpha = self.i_beta = 0.0
        self.u_dc = 0.0
        self.w_m_meas = 0.0
        self.T_meas = 0.0
        self.k_entered = 0

    DETUNABLE = DETUNABLE

    def _make(self, name: str) -> Estimator:
        """An estimator with its options (:func:`~firmware_model.estimators.build_estimator`: the
        option ``detune`` gives it its own model)."""
        return build_estimator(name, self.cfg.model, self.T_s, self.cfg.estimator_options.get(name, {}))

    # -- inputs from other frames ---------------------------------------------------------
    def set_reference(self, mode: int, w_m_ref: float, psi_ref: float, load: float) -> None:
        self.mode, self.w_m_ref, self.psi_ref, self.load_cmd = int(mode), w_m_ref, psi_ref, load

    def set_param(self, name: str, value: float) -> bool:
        """Apply a runtime parameter change (a name of :data:`TARGET_PARAMS`); False if it is
        not a target parameter or the value is refused."""
        if name not in TARGET_PARAMS or not math.isfinite(value):
            return False
        if name == "ctrl.reset":
            self.reset_fault()
        elif name.startswith("est."):
            # The estimator plug-ins' model (detuning at run time). The controller's own
            # flux observer and tuning keep the model compiled at start-up.
            nominal = getattr(self.cfg.model, name[4:])
            if not 1e-3 * nominal <= value <= 1e3 * nominal:
                return False     # refused: the estimator's model would not be integrable
            if not all(getattr(e, "takes_models", True) for e in self.estimators):
                return False     # refused: a plug-in without set_model cannot take it
            for e in self.estimators:
                e.set_model(replace(e.model, **{name[4:]: value}))
        elif name == "ctrl.speed_kp":
            if not 0.0 <= value <= 1e6:
                return False
            self.foc.pi_w.set_gains(value, self.foc.pi_w.k_i)
        elif name == "ctrl.speed_ki":
            if not 0.0 <= value <= 1e9:
                return False
            self.foc.pi_w.set_gains(self.foc.pi_w.k_p, value)
        return True

    # -- the task --------------------------------------------------------------------------
    def step(self, ia_count: int, ib_count: int, enc_count: int, torque_count: int,
             vdc_count: int) -> None:
        """One sample: measurements of t_k in, duties for [t_k+d, t_k+d+1] out (d = output_delay)."""
        self.k += 1
        i_a = ia_count * self._i_k + self._i_0
        i_b = ib_count * self._i_k + self._i_0
        i_alpha = i_a
        i_beta = (i_a + 2.0 * i_b) * _INV_SQRT3
        self.i_alpha, self.i_beta = i_alpha, i_beta
        u_dc = vdc_count * self._v_k + self._v_0
        self.u_dc = u_dc
        self.T_meas = torque_count * self._T_k + self._T_0
        w_m_meas = self.speed.step(enc_count)
        self.w_m_meas = w_m_meas
        u = self._u_applied() if self._u_line else self.u_next
        u_a, u_b = u.real, u.imag
        theta_m = self.speed.theta_m
        self.flux_observer.step(i_alpha, i_beta, u_a, u_b, w_m_meas, theta_m)
        clock = self.clock
        if clock is None:
            for e in self.estimators:
                e.step(i_alpha, i_beta, u_a, u_b, w_m_meas, theta_m)
        else:
            for e, times in zip(self.estimators, self.est_times, strict=True):
                t0 = clock()
                e.step(i_alpha, i_beta, u_a, u_b, w_m_meas, theta_m)
                times.add(clock() - t0)
        fb = self.fb
        if fb is None:
            w_fb, psi_a, psi_b = w_m_meas, self.flux_observer.psi_alpha, self.flux_observer.psi_beta
        else:
            w_fb, psi_a, psi_b = fb.w_m_hat, fb.psi_alpha, fb.psi_beta

        self._protect(i_a, i_b, u_dc, w_m_meas, w_fb)
        state = self._next_state(psi_a, psi_b)
        if state == FLUXING or state == RUN:
            ifoc = self.ifoc
            if ifoc is None:
                u_alpha, u_beta = self.foc.step(i_alpha, i_beta, psi_a, psi_b, w_fb, self.w_m_ref,
                                                self.psi_ref, u_dc, state == RUN)
            else:
                # Indirect FOC: the slip angle for the frame, the open-loop flux for the flux loop.
                u_alpha, u_beta = self.foc.step(i_alpha, i_beta, ifoc.psi * ifoc.c, ifoc.psi * ifoc.s,
                                                w_fb, self.w_m_ref, self.psi_ref, u_dc, state == RUN,
                                                (ifoc.c, ifoc.s))
                ifoc.step(self.foc.i_d, self.foc.i_q_ref, self.psi_ref, w_fb)
            self.d_a, self.d_b, self.d_c = svpwm_duties(u_alpha, u_beta, u_dc)
            self.enable = 1
            if self._compensate:
                self._compensate_duties(i_a, i_b, u_dc)
            else:
                self.u_next = duties_to_voltage(self.d_a, self.d_b, self.d_c, u_dc)
        else:
            self.d_a = self.d_b = self.d_c = 0.5
            self.enable = 0
            self.u_next = 0j
        self.brake_cmd = (self.load_cmd if self.load_cmd > 0.0 and state not in (SAFE, FAULT)
                          else 0.0)

    def _u_applied(self) -> complex:
        """With the duties d > 1 periods late, the voltage over [t_k, t_k+1]: the command of k-d."""
        line = self._u_line
        line.append(self.u_next)
        return line.pop(0)

    def _compensate_duties(self, i_a: float, i_b: float, u_dc: float) -> None:
        """Dead-time and device-drop compensation of the duties of sample k (eqs. 5-6 of
        :mod:`firmware_model.inverter_model`) and the voltage the estimators get at k+1.

        The polarity of each phase is that of the current while the duties apply: with
        ``polarity = "reference"`` the current reference i_d,ref + j i_q,ref rotated to
        alpha-beta by the frame angle advanced to the middle of that period,
        theta + 1.5 omega_s T_s (the delay the FOC compensates), then to phases by the inverse
        Clarke transform; with ``"measured"`` the sampled i_a, i_b, i_c = -i_a - i_b of k.
        ``u_next`` is the firmware's own reconstruction, the Clarke transform of the model's
        pole voltages (eqs. 1-4) of the compensated duties: the command and its model, never a
        bench quantity.
        """
        if self._inv_measured:
            p_a, p_b = i_a, i_b
            p_c = -i_a - i_b
        else:
            foc = self.foc
            th = foc.theta + self._adv * foc.omega_s
            c, s = math.cos(th), math.sin(th)
            i_d, i_q = foc.i_d_ref, foc.i_q_ref
            p_alpha = c * i_d - s * i_q
            p_beta = s * i_d + c * i_q
            p_a = p_alpha
            p_b = -0.5 * p_alpha + _SQRT3_2 * p_beta
            p_c = -0.5 * p_alpha - _SQRT3_2 * p_beta
        dtf, v_on, v_d, r_on, band = self._inv_prm
        self.d_a, self.d_b, self.d_c, u_alpha, u_beta = self._comp_kernel(
            self.d_a, self.d_b, self.d_c, p_a, p_b, p_c, u_dc, dtf, v_on, v_d, r_on, band)
        self.u_next = complex(u_alpha, u_beta)

    def _next_state(self, psi_a: float, psi_b: float) -> int:
        state = self.state
        if state in (SAFE, FAULT):
            return state
        if self.mode == MODE_OFF:
            if state != OFF:
                self._enter(OFF)
            return OFF
        if state == OFF:
            self._enter(FLUXING)
            return FLUXING
        if state == FLUXING:
            self.k_state += 1
            psi = math.hypot(psi_a, psi_b)
            if (self.mode == MODE_RUN and self.k_state >= self.n_flux
                    and psi >= self.cfg.flux_ready * self.psi_ref):
                self._enter(RUN)
                return RUN
            return FLUXING
        if self.mode == MODE_FLUX:
            self._enter(FLUXING)
            return FLUXING
        return RUN

    def _enter(self, state: int) -> None:
        if state in (OFF, SAFE, FAULT):
            self.foc.reset()
            if self.ifoc is not None:
                self.ifoc.reset()
        self.state = state
        self.k_state = 0
        self.k_entered = self.k

    def _protect(self, i_a: float, i_b: float, u_dc: float, w_meas: float, w_fb: float) -> None:
        """The board's protection of sample k (:class:`~firmware_model.protection.Protection`):
        a trip on the fault it names."""
        if self.state == FAULT:
            return
        guard = self.guard
        armed = guard.encoder_check and self.state == RUN and self.k - self.k_entered >= guard.n_arm
        fault = guard.check(i_a, i_b, u_dc, w_meas, w_fb, armed)
        if fault:
            self.trip(fault)

    def trip(self, fault: int) -> None:
        """A protection trip: PWM off, FAULT latched with its code until ``ctrl.reset``."""
        self.trips.append((self.k, fault))
        self.fault = fault
        self._enter(FAULT)
        self._off()

    def safe_state(self, fault: int) -> None:
        """Go to the safe state (PWM off) with a fault code; latched until reset."""
        if self.state in (SAFE, FAULT):
            return
        self.trips.append((self.k, fault))
        self.fault = fault
        self._enter(SAFE)
        self._off()

    def _off(self) -> None:
        self.d_a = self.d_b = self.d_c = 0.5
        self.enable = 0
        self.u_next = 0j
        self._u_line = [0j] * len(self._u_line)
        self.brake_cmd = 0.0

    def reset_fault(self) -> None:
        """The reset command: clear the latched fault and restart from OFF (the estimators from
        their initial state); a cause that is still there trips again at the next sample."""
        if self.state not in (SAFE, FAULT):
            return
        self.fault = 0
        self.guard.reset()
        for e in self.estimators:
            e.reset()
        self._enter(OFF)

    # -- telemetry values -------------------------------------------------------------------
    def telemetry_slots(self) -> tuple[str, ...]:
        """Names of the estimators in telemetry slots 1 and 2."""
        return tuple(e.name for e in (self.tel1, self.tel2) if e is not None)

    def telemetry(self) -> tuple[float, float, float, float, float, float, float, float, float]:
        """(w_meas, w_est, |psi_est|, w_est2, |psi_est2|, i_d_ref, i_q_ref, i_d, i_q)."""
        e1, e2, foc = self.tel1, self.tel2, self.foc
        return (self.w_m_meas, e1.w_m_hat, math.hypot(e1.psi_alpha, e1.psi_beta),
                e2.w_m_hat if e2 else 0.0, math.hypot(e2.psi_alpha, e2.psi_beta) if e2 else 0.0,
                foc.i_d_ref, foc.i_q_ref, foc.i_d, foc.i_q)
