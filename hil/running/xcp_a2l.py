"""The A2L file of a run's target (``hil a2l``, and ``NAME.a2l`` in the run directory)."""

from __future__ import annotations

from dbc.codec import RigCodec
from dbc.protocol import TargetFault, TargetState
from firmware_model.xcp.a2l import XcpOnCanInfo, a2l_text, epk_of
from firmware_model.xcp.daq import board_events
from firmware_model.xcp.target_map import target_memory
from hil.running import nodes
from hil.running.plan import RunPlan


def can_info(plan: RunPlan, codec: RigCodec) -> XcpOnCanInfo:
    """The XCP identifiers and the bit rates of the channel the layout puts XCP on."""
    lay = plan.can.layout
    ch = lay.channel(lay.channel_of("XCP_Res", plan.can.logging))
    return XcpOnCanInfo(codec["XCP_Cmd"].frame_id, codec["XCP_Res"].frame_id, ch.nominal_bitrate, ch.data_bitrate,
                        plan.xcp.fd, ch.name)


def a2l_for(plan: RunPlan, codec: RigCodec | None = None) -> str:
    """The A2L text of the target the plan builds (its estimators, its board's events)."""
    codec = codec or RigCodec()
    app = nodes.application(plan)
    mtu = plan.xcp.mtu
    tables = {"task.state": {int(s): s.name for s in TargetState}, "task.fault": {int(f): f.name for f in TargetFault}}
    info = can_info(plan, codec)
    comment = (f"{plan.name}: board {plan.board.name} at {plan.board.f_s:g} Hz, XCP on CAN channel {info.channel} "
               f"of layout {plan.can.layout.name}")
    memory = target_memory(app)
    return a2l_text(memory, board_events(plan.T_s), info, name=plan.name, comment=comment,
                    max_cto=mtu, max_dto=mtu, value_tables=tables, epk=epk_of(plan.name, memory))
