"""The protocol from the DBC (dbc/protocol.py): value tables and the code agree, signal order
is pinned under the records, frames are told apart by their message."""

from __future__ import annotations

import re

import pytest

from dbc import DBC_PATH
from dbc.codec import DbcError, RigCodec
from dbc.node import PARAM_NAMES
from dbc.protocol import (
    ENUMS,
    MESSAGES,
    RECORDS,
    TABLES,
    USED,
    BenchFault,
    BenchState,
    HilParam,
    HilRef,
    ParamId,
    TargetFault,
    TargetState,
    check,
    load_db,
    value_table,
)
from firmware_model import app as target_app
from hil.experiment import MODES, PARAMS
from hil.running.manager import ManagerState
from host import bench as bench_plant
from host import bench_node


def test_the_shipped_dbc_states_the_protocol():
    assert check(load_db(DBC_PATH), ENUMS) == []


@pytest.mark.parametrize("enum", list(TABLES))
def test_each_enum_is_its_value_tables(enum):
    db = load_db(DBC_PATH)
    for msg, sig in TABLES[enum]:
        assert value_table(db, msg, sig) == {m.name: int(m) for m in ENUMS[enum]}, (msg, sig)
    assert set(USED[enum]) <= set(ENUMS[enum].__members__)


def test_the_codes_the_code_uses_are_the_dbcs():
    # What was drifting before: the encoder fault had no name in Tel_Fault, a SIGTERM stop was
    # reported as BENCH_LOST; the target's states and faults are the DBC's, not literals.
    assert target_app.FAULT_ENCODER == TargetFault.ENCODER
    assert (target_app.OFF, target_app.FLUXING, target_app.RUN, target_app.SAFE, target_app.FAULT) == tuple(
        TargetState[n] for n in ("OFF", "FLUXING", "RUN", "SAFE", "FAULT"))
    assert TargetFault.STOPPED != TargetFault.BENCH_LOST
    assert BenchFault.STOPPED and BenchState.DONE
    assert ManagerState.ABORTED == value_table(load_db(DBC_PATH), "HIL_Status", "HilSts_State")["ABORTED"]
    assert tuple(MODES) == tuple(m.name for m in ENUMS["RefMode"])


def test_every_parameter_has_an_id_and_an_owner_that_takes_it():
    assert set(PARAMS) == set(ParamId.__members__)
    assert set(PARAM_NAMES.values()) == set(PARAMS)
    bench_side = set(bench_plant.BENCH_PARAMS) | set(bench_plant.SENSOR_FAULTS) | set(bench_node.NODE_PARAMS)
    assert bench_side == {p for p, node in PARAMS.items() if node == "BENCH"}
    assert set(target_app.TARGET_PARAMS) == {p for p, node in PARAMS.items() if node == "TARGET"}


def test_records_are_the_messages_signals_in_dbc_order():
    codec = RigCodec()
    for name, sigs in MESSAGES.items():
        c = codec[name]
        assert RECORDS[name]._fields == sigs == c.signal_names
        assert c.record is RECORDS[name]
        f = c.decode(bytes(c.length))
        assert type(f) is RECORDS[name] and len(f) == len(sigs)


def _edit(tmp_path, old: str, new: str, count: int = -1):
    text = DBC_PATH.read_text()
    assert old in text
    p = tmp_path / "edited.dbc"
    p.write_text(text.replace(old, new, count))
    return p


def test_a_dbc_with_two_signals_swapped_is_refused(tmp_path):
    """Positional encoders and records rely on the order: a DBC that moves a signal is refused
    (here Pwm_DutyA and Pwm_DutyB exchange names, a change no layout check would see)."""
    text = DBC_PATH.read_text()
    swapped = text.replace("SG_ Pwm_DutyA :", "SG_ Pwm_DutyX :").replace(
        "SG_ Pwm_DutyB :", "SG_ Pwm_DutyA :").replace("SG_ Pwm_DutyX :", "SG_ Pwm_DutyB :")
    p = tmp_path / "swapped.dbc"
    p.write_text(swapped)
    with pytest.raises(DbcError, match=re.escape("TGT_Pwm has its signals in the order Pwm_Seq, Pwm_DutyB, "
                                                 "Pwm_DutyA")):
        RigCodec(p)


def test_a_dbc_whose_value_table_drifted_is_refused(tmp_path):
    p = _edit(tmp_path, '5 "ESTIMATOR_DIVERGED" 6 "ENCODER" 10 "BENCH_LOST"',
              '5 "ESTIMATOR_DIVERGED" 10 "BENCH_LOST"')
    with pytest.raises(DbcError, match="value table Tel_Fault lacks ENCODER"):
        RigCodec(p)
    p = _edit(tmp_path, '6 "ENCODER"', '6 "ENCODER_LOST"', count=1)     # Tel_Fault only
    with pytest.raises(DbcError, match="value tables Tel_Fault and TgtSts_Fault differ"):
        RigCodec(p)
    p = _edit(tmp_path, '13 "STOPPED" ;\nVAL_ 1794', '14 "STOPPED" ;\nVAL_ 1794')
    with pytest.raises(DbcError, match="value table Tel_Fault differs from the rig's"):
        RigCodec(p)
    assert RigCodec(p, protocol=False).by_name["TGT_Pwm"]     # any DBC decodes a trace


def test_frames_are_dispatched_by_message_not_length():
    """A reference and a parameter frame reach their handlers by record type, whatever their length."""
    from dbc.node import BusNode

    class Probe(BusNode):
        def __init__(self):
            self.got, self.params_refused = [], 0

        def on_ref(self, f):
            self.got.append(("ref", f.Ref_Speed))

        def on_param(self, name, value):
            self.got.append(("param", name, value))
            return True

    n = Probe()
    n.apply(HilRef(5, 2, 10.0, 0.5, 1.0, 0))
    n.apply(HilParam(5, 1, int(ParamId["motor.R_s"]), 2.0, 0))
    n.apply(HilParam(5, 1, 9999, 2.0, 0))           # an ID the DBC does not name: refused, counted
    assert n.got == [("ref", 10.0), ("param", "motor.R_s", 2.0)] and n.params_refused == 1
