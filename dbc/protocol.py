"""The rig's protocol as ``rig.dbc`` states it: enums from its value tables, a record per message.

Generated when the package loads, from the shipped DBC; nothing here is typed by hand but
what the code relies on, and that is checked against the DBC:

- :data:`MESSAGES`: the messages the nodes send and read, each with its signals **in the
  DBC's order** (the order of the encoders' arguments and of the records' fields). A DBC
  whose order differs is refused (:class:`~dbc.codec.RigCodec` says which message).
- one record type per message (a ``NamedTuple``): ``BenchMeas``, ``TgtPwm``, ``HilRef``, ...,
  fields named after the signals. Decoders return them; ``type(frame) is HilRef`` tells a
  frame's message, never its length.
- one ``IntEnum`` per value table: :class:`BenchState`, :class:`BenchFault`,
  :class:`TargetState`, :class:`TargetFault`, :class:`ManagerState`, :class:`RefMode`,
  :class:`PwmEnable`, :class:`ParamNode`, :class:`ParamId` (members named as in the DBC:
  ``ParamId["motor.R_s"]``). Where two signals share a table (``Tel_State`` and
  ``TgtSts_State``) both must be equal; :data:`USED` lists the members the code names, and a
  DBC that lacks one is refused at import.
"""

from __future__ import annotations

import functools
from collections import namedtuple
from enum import IntEnum
from pathlib import Path

import cantools

from dbc import DBC_PATH

#: Messages the nodes rely on, with their signals in DBC order (= encode argument order).
MESSAGES: dict[str, tuple[str, ...]] = {
    "BENCH_Meas": ("Meas_Seq", "Meas_IaAdc", "Meas_IbAdc", "Meas_EncCount", "Meas_TorqueAdc",
                   "Meas_VdcAdc", "Meas_BenchState", "Meas_Crc"),
    "BENCH_Adc": ("Adc_Seq", "Adc_IaAdc", "Adc_IbAdc", "Adc_EncCount", "Adc_Crc"),
    "BENCH_Aux": ("Aux_Seq", "Aux_TorqueAdc", "Aux_VdcAdc", "Aux_BenchState", "Aux_Crc"),
    "TGT_Pwm": ("Pwm_Seq", "Pwm_DutyA", "Pwm_DutyB", "Pwm_DutyC", "Pwm_Enable", "Pwm_BrakeCmd", "Pwm_Crc"),
    "HIL_Ref": ("Ref_Seq", "Ref_Mode", "Ref_Speed", "Ref_Flux", "Ref_Load", "Ref_Crc"),
    "HIL_Param": ("Param_Seq", "Param_Node", "Param_Id", "Param_Value", "Param_Crc"),
    "TGT_Telemetry": ("Tel_Seq", "Tel_State", "Tel_Fault", "Tel_Turnaround", "Tel_Overruns",
                      "Tel_SpeedMeas", "Tel_SpeedEst", "Tel_FluxEst", "Tel_SpeedEst2",
                      "Tel_FluxEst2", "Tel_IsdRef", "Tel_IsqRef", "Tel_Isd", "Tel_Isq"),
    "BENCH_Truth": ("Tru_Seq", "Tru_Speed", "Tru_Theta", "Tru_Te", "Tru_Load", "Tru_PsiA",
                    "Tru_PsiB", "Tru_IsA", "Tru_IsB", "Tru_UsA", "Tru_UsB"),
    "BENCH_Status": ("BenchSts_Seq", "BenchSts_Sample", "BenchSts_State", "BenchSts_Fault"),
    "BENCH_Timing": ("BenchTim_Seq", "BenchTim_Jitter", "BenchTim_JitterMax", "BenchTim_Overruns"),
    "TGT_Status": ("TgtSts_Seq", "TgtSts_Sample", "TgtSts_State", "TgtSts_Fault"),
    "HIL_Status": ("HilSts_Seq", "HilSts_Sample", "HilSts_State", "HilSts_Fault"),
}

#: Enum name -> the (message, signal) value tables it is made of (all must be equal).
TABLES: dict[str, tuple[tuple[str, str], ...]] = {
    "BenchState": (("BENCH_Meas", "Meas_BenchState"), ("BENCH_Aux", "Aux_BenchState"),
                   ("BENCH_Status", "BenchSts_State")),
    "BenchFault": (("BENCH_Status", "BenchSts_Fault"),),
    "TargetState": (("TGT_Telemetry", "Tel_State"), ("TGT_Status", "TgtSts_State")),
    "TargetFault": (("TGT_Telemetry", "Tel_Fault"), ("TGT_Status", "TgtSts_Fault")),
    "ManagerState": (("HIL_Status", "HilSts_State"),),
    "RefMode": (("HIL_Ref", "Ref_Mode"),),
    "PwmEnable": (("TGT_Pwm", "Pwm_Enable"),),
    "ParamNode": (("HIL_Param", "Param_Node"),),
    "ParamId": (("HIL_Param", "Param_Id"),),
}

#: The members the code names (a DBC without one of them is refused).
USED: dict[str, tuple[str, ...]] = {
    "BenchState": ("INIT", "RUNNING", "SAFE", "FAULT", "DONE"),
    "BenchFault": ("NONE", "PWM_TIMEOUT", "STOPPED", "TARGET_LOST", "MANAGER_LOST"),
    "TargetState": ("OFF", "FLUXING", "RUN", "SAFE", "FAULT"),
    "TargetFault": ("NONE", "OVERCURRENT", "OVERSPEED", "DC_UNDERVOLTAGE", "DC_OVERVOLTAGE",
                    "ESTIMATOR_DIVERGED", "ENCODER", "BENCH_LOST", "MEAS_TIMEOUT", "MANAGER_LOST",
                    "STOPPED"),
    "ManagerState": ("IDLE", "RUNNING", "DONE", "ABORTED"),
    "RefMode": ("OFF", "FLUX", "RUN"),
    "PwmEnable": ("OFF", "ON"),
    "ParamNode": ("BENCH", "TARGET"),
    "ParamId": (),      # every schedulable parameter; checked by hil.experiment's PARAMS
}


class ProtocolError(ValueError):
    """The DBC does not state the protocol the code relies on."""


@functools.cache
def load_db(path: str | Path = DBC_PATH) -> cantools.database.Database:
    """The DBC loaded with cantools (strict), once per path."""
    return cantools.database.load_file(str(path), strict=True)


def value_table(db: cantools.database.Database, message: str, signal: str) -> dict[str, int]:
    """A signal's value table as name -> value."""
    sig = db.get_message_by_name(message).get_signal_by_name(signal)
    return {str(name): int(value) for value, name in (sig.choices or {}).items()}


def check(db: cantools.database.Database, reference: dict[str, type[IntEnum]] | None = None) -> list[str]:
    """What the DBC lacks of the protocol: its messages and their signal order, the value
    tables (each equal to ``reference``'s enum when given: the code's values), the members the
    code names. Empty: the DBC states the protocol."""
    problems = []
    names = {m.name: m for m in db.messages}
    for msg, sigs in MESSAGES.items():
        if msg not in names:
            problems.append(f"message {msg} is missing")
            continue
        have = tuple(s.name for s in names[msg].signals)
        missing = [s for s in sigs if s not in have]
        extra = [s for s in have if s not in sigs]
        if missing:
            problems.append(f"message {msg} lacks signal(s) {', '.join(missing)}")
        if extra:
            problems.append(f"message {msg} has signal(s) the rig does not know: {', '.join(extra)}")
        if not missing and not extra and have != sigs:
            problems.append(f"message {msg} has its signals in the order {', '.join(have)}; the rig "
                            f"expects {', '.join(sigs)}")
    if problems:
        return problems
    for enum, tables in TABLES.items():
        first = value_table(db, *tables[0])
        for t in tables[1:]:
            if value_table(db, *t) != first:
                problems.append(f"value tables {tables[0][1]} and {t[1]} differ")
        missing = [m for m in USED[enum] if m not in first]
        if missing:
            problems.append(f"value table {tables[0][1]} lacks {', '.join(missing)}")
        if reference is not None and enum in reference:
            want = {m.name: int(m) for m in reference[enum]}
            if first != want:
                diff = sorted(set(first.items()) ^ set(want.items()), key=str)
                problems.append(f"value table {tables[0][1]} differs from the rig's "
                                f"({', '.join(f'{v} {n!r}' for n, v in diff)})")
    return problems


def _records() -> dict[str, type]:
    return {m: namedtuple(m.title().replace("_", ""), sigs) for m, sigs in MESSAGES.items()}


def _enums(db: cantools.database.Database) -> dict[str, type[IntEnum]]:
    problems = check(db)
    if problems:
        raise ProtocolError(f"{DBC_PATH}: " + "; ".join(problems))
    return {name: IntEnum(name, value_table(db, *tables[0])) for name, tables in TABLES.items()}


#: Record type of each message in :data:`MESSAGES`, by message name.
RECORDS: dict[str, type] = _records()
BenchMeas = RECORDS["BENCH_Meas"]
BenchAdc = RECORDS["BENCH_Adc"]
BenchAux = RECORDS["BENCH_Aux"]
TgtPwm = RECORDS["TGT_Pwm"]
HilRef = RECORDS["HIL_Ref"]
HilParam = RECORDS["HIL_Param"]
TgtTelemetry = RECORDS["TGT_Telemetry"]
BenchTruth = RECORDS["BENCH_Truth"]
BenchStatus = RECORDS["BENCH_Status"]
BenchTiming = RECORDS["BENCH_Timing"]
TgtStatus = RECORDS["TGT_Status"]
HilStatus = RECORDS["HIL_Status"]

_E = _enums(load_db())
BenchState: type[IntEnum] = _E["BenchState"]
BenchFault: type[IntEnum] = _E["BenchFault"]
TargetState: type[IntEnum] = _E["TargetState"]
TargetFault: type[IntEnum] = _E["TargetFault"]
ManagerState: type[IntEnum] = _E["ManagerState"]
RefMode: type[IntEnum] = _E["RefMode"]
PwmEnable: type[IntEnum] = _E["PwmEnable"]
ParamNode: type[IntEnum] = _E["ParamNode"]
ParamId: type[IntEnum] = _E["ParamId"]
ENUMS: dict[str, type[IntEnum]] = _E

__all__ = ["ENUMS", "MESSAGES", "RECORDS", "TABLES", "USED", "BenchAdc", "BenchAux", "BenchFault", "BenchMeas",
           "BenchState", "BenchStatus", "BenchTiming", "BenchTruth", "HilParam", "HilRef", "HilStatus", "ManagerState",
           "ParamId", "ParamNode", "ProtocolError", "PwmEnable", "RefMode", "TargetFault", "TargetState",
           "TgtPwm", "TgtStatus", "TgtTelemetry", "check", "load_db", "value_table"]
