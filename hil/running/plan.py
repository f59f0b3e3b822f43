"""The run plan: an experiment turned once into what every part of a run needs.

:func:`RunPlan.of` reads the validated experiment (``Experiment.config``) and builds the
board, the sample count, the bench's and the target's configurations (through
:mod:`hil.running.build`), the nodes' and the manager's settings, the faults (their frame
names checked against the DBC) and the metrics' settings. Everything that runs an
experiment, in one process (:mod:`hil.running.inprocess`), as processes
(:mod:`hil.running.node`) or in a sweep, takes the plan; nothing else reads the raw
configuration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from dbc.budget import Budget
from dbc.codec import RigCodec
from dbc.layouts import CanLayout, get_layout
from firmware_model.app import TargetConfig
from firmware_model.boards import BoardProfile, get_board
from hil.errors import HilError
from hil.experiment import Experiment
from hil.experiment.bus import run_budget
from hil.running import build
from hil.running.faults import FaultSpec, specs
from host.bench import BenchConfig
from host.motor_params import MotorParams


@dataclass(frozen=True)
class BenchNodeSettings:
    """``[bench]`` settings of the bench node: ground truth every ``truth_every`` samples; the
    inverter off after ``pwm_timeout`` consecutive samples without duties."""

    truth_every: int
    pwm_timeout: int


@dataclass(frozen=True)
class TargetNodeSettings:
    """``[target]`` settings of the target node (timeouts in samples)."""

    telemetry_every: int
    report_timing: bool
    meas_timeout: int
    manager_timeout: int


@dataclass(frozen=True)
class CanSettings:
    """``[can]``: the layout (its budget checked), where telemetry and truth go, whether the
    in-process bus takes wire time, the board's task time, and how many samples ahead the
    manager sends its frames when frames take time (so that they take effect at their sample)."""

    layout: CanLayout
    logging: str
    wire_time: bool
    task_time: float
    budget: Budget
    lead: int

    def route(self, codec: RigCodec) -> dict[int, int]:
        """Frame ID -> the physical channel's number (0-based)."""
        return {c.frame_id: self.layout.index_of(name, self.logging) - 1 for name, c in codec.by_name.items()}


@dataclass(frozen=True)
class XcpSettings:
    """``[xcp]``: the target's XCP-on-CAN slave (docs/xcp.md)."""

    enabled: bool = False
    fd: bool = True
    dto_rate: float = 1000.0
    cmd_rate: float = 100.0
    hold: bool = False
    hold_timeout: float = 60.0

    @property
    def mtu(self) -> int:
        """MAX_CTO = MAX_DTO: 64 bytes on CAN FD, 8 on classic CAN."""
        return 64 if self.fd else 8


@dataclass(frozen=True)
class MetricsSettings:
    """``[metrics]``: the settling time, the named estimation windows and the transient band."""

    settle: float
    windows: dict[str, list[float]]
    transient_band: float


@dataclass(frozen=True)
class RunPlan:
    """Everything a run needs, resolved once from the experiment."""

    exp: Experiment
    board: BoardProfile
    n: int                          # samples to run
    bench: BenchConfig
    target: TargetConfig
    bench_node: BenchNodeSettings
    target_node: TargetNodeSettings
    metrics: MetricsSettings
    can: CanSettings | None = None
    faults: list[FaultSpec] = field(default_factory=list)
    calibration: dict[str, float] = field(default_factory=dict)
    motor: MotorParams | None = None    # the motor set (nameplate), for run.json
    paper: dict[str, Any] = field(default_factory=dict)
    xcp: XcpSettings = field(default_factory=XcpSettings)

    @property
    def T_s(self) -> float:
        return self.board.T_s

    @property
    def name(self) -> str:
        return self.exp.name

    @classmethod
    def of(cls, exp: Experiment, codec: RigCodec | None = None, emulated: bool = True) -> RunPlan:
        """The plan of a validated experiment; a configuration the nodes refuse, a run shorter than
        one sample or a fault on a frame the DBC lacks raise :class:`HilError`. ``emulated``: the
        run's bus can emulate wire time (the in-process ``hil_virtual``); across processes and on
        python-can's stock virtual bus it cannot, and ``[can] wire_time`` has no effect there."""
        codec = codec or RigCodec()
        board, n = samples(exp)
        if n < 1:
            raise HilError(f"{exp.source}: duration {exp.duration} s is shorter than one sample ({board.T_s} s)")
        cfg = exp.config
        can_settings = can_of(exp, board, emulated=emulated)
        b, t, m = cfg["bench"], cfg["target"], cfg["metrics"]
        d = t["output_delay"] or (can_settings.budget.delay_periods if can_settings.wire_time else 1)
        try:
            bench, target = build.bench_config(exp, board), build.target_config(exp, board, d)
        except (TypeError, ValueError) as exc:
            raise HilError(f"{exp.source}: {exc}") from None
        return cls(
            exp=exp, board=board, n=n, bench=bench, target=target,
            bench_node=BenchNodeSettings(b["truth_every"], b["pwm_timeout"]),
            target_node=TargetNodeSettings(t["telemetry_every"], t["report_timing"], t["meas_timeout"],
                                           max(1, round(t["manager_timeout"] / board.T_s))),
            metrics=MetricsSettings(m["settle"], dict(m["windows"]), m["transient_band"]), can=can_settings,
            faults=fault_specs(exp, codec), calibration=build.calibration_dict(exp),
            motor=build.get_motor(exp.motor), paper=dict(cfg["paper"]), xcp=XcpSettings(**cfg["xcp"]))


def can_of(exp: Experiment, board: BoardProfile, wall: bool = False, emulated: bool = True) -> CanSettings:
    """The experiment's bus settings; a layout whose hot path cannot fit the board's period raises
    :class:`HilError` with the figures. Wire time only where the bus can emulate it."""
    c = exp.config["can"]
    ramps = any(e.ramp > 0 for e in exp.schedule)
    bud = run_budget(exp.config, ramps, wall)
    problems = bud.problems()
    if problems:
        raise HilError(f"{exp.source}: " + "; ".join(problems) + " (see `hil budget`; [can] layout chooses another)")
    wire = bool(c["wire_time"]) and emulated
    return CanSettings(get_layout(c["layout"]), c["logging"], wire, float(c["task_time"]), bud,
                       lead=max(1, math.ceil(1e-3 / board.T_s - 1e-9)) if wire else 0)


def samples(exp: Experiment, duration: float | None = None) -> tuple[BoardProfile, int]:
    """The experiment's board and how many of its samples ``duration`` (default: the
    experiment's) is: the one place that computes the sample count."""
    board = get_board(exp.board)
    return board, round((exp.duration if duration is None else duration) / board.T_s)


def fault_specs(exp: Experiment, codec: RigCodec) -> list[FaultSpec]:
    """The experiment's faults, with each frame name checked against the DBC."""
    raw = exp.config["faults"]
    senders = {}
    for name, c in codec.by_name.items():
        tx = [s for s in c.message.senders if s in ("BENCH", "TARGET", "HIL")]
        senders[name] = {"BENCH": "bench", "TARGET": "target", "HIL": "hil"}[tx[0]] if tx else None
    for n, f in enumerate(raw, 1):
        fr = f.get("frame")
        if fr is not None and fr not in codec.by_name:
            raise HilError(f"{exp.source}: [faults #{n}] frame: {fr!r} is not a frame of {codec.path.name} "
                           f"(frames: {', '.join(codec.by_name)})")
        if fr is not None and senders.get(fr) is None:
            raise HilError(f"{exp.source}: [faults #{n}] frame: {fr!r} has no sender among the rig's nodes")
    return specs(raw, senders)
