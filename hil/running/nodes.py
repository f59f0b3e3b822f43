"""The rig's three nodes built from a run plan: the one place that constructs them, for
``hil run`` (all three in one process) and ``hil rig`` (one per process)."""

from __future__ import annotations

import can

from dbc.codec import RigCodec
from firmware_model.app import TargetApplication
from firmware_model.target_node import TargetNode
from firmware_model.xcp.a2l import a2l_name, epk_of
from firmware_model.xcp.daq import board_events
from firmware_model.xcp.on_can import XcpOnCan
from firmware_model.xcp.slave import XcpSlave
from firmware_model.xcp.target_map import target_memory
from hil.errors import HilError
from hil.running.manager import ExperimentManager
from hil.running.plan import RunPlan
from host.bench import Bench
from host.bench_node import BenchNode


def bench(plan: RunPlan) -> Bench:
    """The plant and sensors; a configuration they refuse raises :class:`HilError`."""
    try:
        return Bench(plan.bench)
    except (TypeError, ValueError) as exc:
        raise HilError(f"{plan.exp.source}: {exc}") from None


def application(plan: RunPlan) -> TargetApplication:
    """The board's application; a configuration it refuses raises :class:`HilError`."""
    try:
        return TargetApplication(plan.target)
    except (TypeError, ValueError) as exc:
        raise HilError(f"{plan.exp.source}: {exc}") from None


def bench_node(plan: RunPlan, bus: can.BusABC, codec: RigCodec, plant: Bench | None = None, *,
               pwm_timeout: int | None = None) -> BenchNode:
    """The bench node on its bus; ``pwm_timeout`` overrides the plan's (samples)."""
    s, c = plan.bench_node, plan.can
    return BenchNode(bus, codec, plant or bench(plan), truth_every=s.truth_every,
                     pwm_timeout=s.pwm_timeout if pwm_timeout is None else pwm_timeout,
                     meas=c.layout.meas, aux_every=max(1, round(c.layout.aux_period / plan.T_s)),
                     design_delay=plan.target.foc.output_delay)


def target_node(plan: RunPlan, bus: can.BusABC, codec: RigCodec, app: TargetApplication | None = None, *,
                wire_time: bool = False) -> TargetNode:
    """The target node (the board's application and its task timer) on its bus; with
    ``wire_time`` its frames are stamped after the board's task time, else half a period on."""
    app = app or application(plan)
    s, c = plan.target_node, plan.can
    node = TargetNode(bus, codec, app, telemetry_every=s.telemetry_every, report_timing=s.report_timing,
                      meas_timeout=s.meas_timeout, manager_timeout=s.manager_timeout, meas=c.layout.meas,
                      task_time=c.task_time if wire_time else None)
    if plan.xcp.enabled:
        node.attach_xcp(xcp_slave(plan, bus, codec, node))
    return node


def xcp_slave(plan: RunPlan, bus: can.BusABC, codec: RigCodec, node: TargetNode) -> XcpOnCan:
    """The target's XCP slave on its bus (``[xcp]``), over the memory map of its application."""
    x = plan.xcp
    mtu = x.mtu
    memory = target_memory(node.app, node)
    slave = XcpSlave(memory, board_events(plan.T_s), plan.T_s, max_cto=mtu, max_dto=mtu,
                     dto_rate=x.dto_rate, ident=a2l_name(plan.name), epk=epk_of(plan.name, memory))
    return XcpOnCan(bus, slave, codec["XCP_Cmd"].frame_id, codec["XCP_Res"].frame_id, x.fd, hold=x.hold,
                    hold_timeout=x.hold_timeout)


def manager(plan: RunPlan, bus: can.BusABC, codec: RigCodec, *, auto_start: bool = True) -> ExperimentManager:
    """The experiment manager (the schedule's references and parameter changes) on its bus."""
    return ExperimentManager(bus, codec, plan.exp.schedule, plan.T_s, plan.n, auto_start=auto_start)
