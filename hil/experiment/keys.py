"""The experiment format: every key of an experiment, its checker and its default.

:data:`SCHEMA` is the top-level table (checked by :func:`hil.experiment.schema.validate`);
the arrays of tables ``[[schedule]]`` and ``[[faults]]`` have their entries' keys in
:data:`SCHEDULE_KEYS` and :data:`FAULT_KEYS`. See ``docs/experiments.md``.
"""

from __future__ import annotations

from typing import Any

from dbc.layouts import LAYOUTS, LOGGING_MODES
from dbc.protocol import RefMode
from hil.experiment.monte_carlo import MonteCarlo
from hil.experiment.schema import Bool, Num, Resolved, Str, StrList, Table, Windows
from hil.experiment.sweeps import Grid, Variants

BOARDS = ("DS1103", "DS1104")
MODES = tuple(m.name for m in RefMode)     # the DBC's Ref_Mode table: OFF, FLUX, RUN
LOADS = ("brake", "active", "none")

# Parameter names that a schedule entry can change at run time, with the node that owns
# them; the IDs are the DBC's Param_Id value table (checked against it when the rig starts).
PARAMS = {
    "motor.R_s": "BENCH", "motor.R_R": "BENCH", "motor.L_M": "BENCH", "motor.L_sigma": "BENCH",
    "motor.J": "BENCH", "motor.F": "BENCH", "inverter.u_dc": "BENCH", "bench.reset": "BENCH",
    "est.R_s": "TARGET", "est.R_R": "TARGET", "est.L_M": "TARGET", "est.L_sigma": "TARGET",
    "ctrl.speed_kp": "TARGET", "ctrl.speed_ki": "TARGET", "ctrl.reset": "TARGET",
    # Sensor faults of the bench (host.bench.SensorFaults).
    "fault.ia_offset": "BENCH", "fault.ia_gain": "BENCH", "fault.ib_offset": "BENCH",
    "fault.ib_gain": "BENCH", "fault.ia_drift": "BENCH", "fault.ib_drift": "BENCH",
    "fault.enc_line_loss": "BENCH", "fault.enc_glitch_rate": "BENCH", "fault.torque_dropout": "BENCH",
}

BOARD_DEFAULT = Resolved("BOARD_DEFAULT")   # schema default filled in from the board after validation
SAME_AS_V_ON = Resolved("SAME_AS_V_ON")     # schema default: the diode drop equals the IGBT's unless given

POS = Num(0.0, lo_open=True)
NONNEG = Num(0.0)

SCHEMA: dict[str, Any] = {
    "name": (Str(), None),
    "description": (Str(), ""),
    "profile": (Str(), ""),
    "board": (Str(BOARDS), None),
    "motor": (Str(), None),
    "duration": (Num(0.0, 3600.0, lo_open=True), None),
    "seed": (Num(0, 2**63 - 1, integer=True), 0),
    "target": {
        "estimators": (StrList(), []),
        "feedback": (Str(), "encoder"),
        "orientation": (Str(("direct", "indirect")), "direct"),
        "fluxing_time": (Num(0.0, 60.0), 0.5),
        "flux_ready": (Num(0.0, 1.0), 0.9),
        "speed_window": (Num(0.0, 1.0, lo_open=True), 2e-3),
        "speed_tau": (Num(0.0, 1.0), 2e-3),
        "report_timing": (Bool(), True),
        "telemetry_every": (Num(1, 1_000_000, integer=True), BOARD_DEFAULT),
        "meas_timeout": (Num(1, 1_000_000, integer=True), 10),
        # periods from a sample to the PWM update of its duties, as the firmware assumes
        # (FOC angle advance, estimators' voltage); 0: the bus budget's (1 without wire time)
        "output_delay": (Num(0, 4, integer=True), 0),
        "manager_timeout": (Num(0.0, 60.0, lo_open=True), 0.1),
        "protection": {
            "i_trip": (POS, 9.0),
            "w_trip": (POS, 300.0),
            "u_dc_min": (Num(0.0, 1.0), 0.5),
            "u_dc_max": (Num(1.0, 10.0), 1.25),
            "n_trip": (Num(1, 1_000_000, integer=True), 10),
            "innovation_max": (POS, 1.0),
            "divergence_time": (Num(0.0, 60.0, lo_open=True), 0.02),
            "encoder_mismatch": (NONNEG, 0.0),
            "encoder_arm_time": (Num(0.0, 3600.0), 0.2),
        },
        "controller": {
            "alpha_c": (NONNEG, 0.0),
            "alpha_psi": (POS, 30.0),
            "w_n_speed": (POS, 30.0),
            "zeta_speed": (POS, 1.0),
            "i_max": (POS, 6.0),
            "T_max": (POS, 6.0),
            "delay_compensation": (Bool(), True),
        },
        "model": {   # the firmware's motor model as factors of the bench motor's parameters
            "R_s": (POS, 1.0), "R_R": (POS, 1.0), "L_M": (POS, 1.0),
            "L_sigma": (POS, 1.0), "J": (POS, 1.0), "F": (POS, 1.0),
        },
        "estimator_options": (Table(), {}),
        "inverter_model": {   # what the firmware believes of the inverter, and its compensation
            "compensate": (Bool(), False),
            "dead_time": (NONNEG, 0.0), "v_on": (NONNEG, 0.0), "v_on_diode": (NONNEG, SAME_AS_V_ON),
            "r_on": (NONNEG, 0.0), "band": (POS, 0.1),
            "polarity": (Str(("reference", "measured")), "reference"),
        },
    },
    "bench": {
        "u_dc": (Num(1.0, 2000.0), BOARD_DEFAULT),
        "n_sub": (Num(1, 64, integer=True), 1),
        "load": (Str(LOADS), "brake"),
        "truth_every": (Num(1, 1_000_000, integer=True), BOARD_DEFAULT),
        "pwm_timeout": (Num(1, 1_000_000, integer=True), 10),
        "shaft_ripple": (NONNEG, 0.0),
        "shaft_ripple_order": (Num(1, 1000, integer=True), 1),
        "brake": {
            "T_max": (POS, 7.5), "tau_coil": (POS, 0.06), "tau_torque": (POS, 0.14),
            "T_drag": (NONNEG, 0.04),
        },
        "inverter": {
            "model": (Str(("averaged", "switching")), "averaged"),
            "dead_time": (NONNEG, 0.0), "v_on": (NONNEG, 0.0), "v_on_diode": (NONNEG, SAME_AS_V_ON),
            "r_on": (NONNEG, 0.0), "min_pulse": (NONNEG, 0.0), "f_pwm": (NONNEG, BOARD_DEFAULT),
            "adc_delay": (NONNEG, 0.0),
        },
        "dc_link": {"capacitance": (NONNEG, 0.0), "r_source": (NONNEG, 0.0)},
        "saturation": {"enabled": (Bool(), False), "L_M0_ratio": (Num(1.0, 5.0), 1.25),
                       "S": (Num(1.0, 20.0), 7.0)},
        "thermal": {
            "enabled": (Bool(), False), "T_ambient": (Num(-50.0, 200.0), 20.0),
            "T_ref": (Num(-50.0, 200.0), 20.0), "T_stator_init": (Num(-50.0, 250.0), 20.0),
            "T_rotor_init": (Num(-50.0, 250.0), 20.0),
            "R_th_stator": (POS, 0.5), "C_th_stator": (POS, 2400.0),
            "R_th_rotor": (POS, 0.4), "C_th_rotor": (POS, 1500.0),
            "alpha_stator": (Num(0.0, 0.1), 3.93e-3), "alpha_rotor": (Num(0.0, 0.1), 3.93e-3),
        },
        "as_built": {   # the bench motor as built: the motor set's (nameplate) parameters times these
            "R_s": (POS, 1.0), "R_R": (POS, 1.0), "L_M": (POS, 1.0),
            "L_sigma": (POS, 1.0), "J": (POS, 1.0), "F": (POS, 1.0),
        },
    },
    "can": {    # the bus (dbc.layouts, dbc.budget, hil.interfaces.wire); see docs/can-matrix.md
        "layout": (Str(tuple(LAYOUTS)), BOARD_DEFAULT),
        "logging": (Str(LOGGING_MODES), "channel"),
        "wire_time": (Bool(), True),
        "task_time": (Num(0.0, 0.01), BOARD_DEFAULT),
    },
    "xcp": {    # the target's XCP-on-CAN slave (firmware_model.xcp); see docs/xcp.md
        "enabled": (Bool(), False),
        "fd": (Bool(), True),                       # CAN FD frames with BRS, MAX_CTO = MAX_DTO = 64 (false: classic, 8)
        "dto_rate": (Num(0.0, 1e6), 1000.0),        # DTOs per second the budget reserves, the most DAQ may send
        "cmd_rate": (Num(0.0, 1e5), 100.0),         # commands per second the budget reserves (each answered)
        "hold": (Bool(), False),                    # lockstep: the run waits for the master to start DAQ
        # s of wall time the hold waits at most: under the 120 s after which a silent lockstep peer
        # counts as gone (hil.running.node.LOCKSTEP_SILENCE; the bench is silent while the target holds)
        "hold_timeout": (Num(0.1, 100.0), 60.0),
    },
    "sensors": {
        "current_gain": (POS, 1.0), "current_offset": (Num(-10.0, 10.0), 0.0),
        "current_noise": (NONNEG, 0.0),
        "torque_gain": (POS, 1.0), "torque_offset": (Num(-10.0, 10.0), 0.0),
        "torque_noise": (NONNEG, 0.0), "torque_ripple": (NONNEG, 0.0),
        "vdc_gain": (POS, 0.01), "vdc_noise": (NONNEG, 0.0),
        "encoder_lines": (Num(1, 1 << 20, integer=True), 2048),
        "ia_gain_error": (Num(-0.5, 0.5), 0.0), "ib_gain_error": (Num(-0.5, 0.5), 0.0),
        "ia_offset": (Num(-10.0, 10.0), 0.0), "ib_offset": (Num(-10.0, 10.0), 0.0),
    },
    "metrics": {
        "settle": (NONNEG, 0.3),
        "windows": (Windows(), {}),
        "transient_band": (POS, 2.0),
    },
    "sweep": {
        "variants": (Variants(), []),
        "grid": (Grid(), {}),
        "monte_carlo": (MonteCarlo(), {}),
    },
    "paper": (Table(), {}),
}

SCHEDULE_KEYS: dict[str, Any] = {
    "t": Num(0.0),
    "mode": Str(MODES),
    "speed": Num(-1000.0, 1000.0),
    "flux": Num(0.0, 3.0),
    "load": Num(-30.0, 30.0),
    "ramp": Num(0.0, 3600.0),
    "param": Table(),
    "note": Str(),
}

FAULT_KEYS: dict[str, Any] = {
    "kind": Str(("drop", "delay", "duplicate", "reorder", "corrupt", "error_frame", "bus_off", "stop")),
    "t": Num(0.0),
    "frame": Str(),
    "node": Str(("bench", "target", "hil")),
    "count": Num(1, 1_000_000_000, integer=True),
    "duration": Num(0.0, 3600.0),
    "rate": Num(0.0, 1.0, lo_open=True),
    "delay": Num(1, 1_000_000, integer=True),
    "bits": Num(1, 512, integer=True),
    "note": Str(),
}
FRAME_FAULTS = ("drop", "delay", "duplicate", "reorder", "corrupt", "error_frame")   # the others hit a node

# The DC link voltage of each board's bench when [bench] u_dc is not given (BOARD_DEFAULT).
BOARD_DEFAULT_U_DC = {"DS1103": 620.0, "DS1104": 325.0}
