"""The bus defaults of a validated configuration: the board's CAN layout and task time, and the
decimation of telemetry and truth that keeps the layout's channels under 90 % when not given."""

from __future__ import annotations

from typing import Any

from dbc.budget import Budget, budget, fitting_every
from dbc.layouts import CanLayout, get_layout
from dbc.protocol import load_db
from hil.experiment.keys import BOARD_DEFAULT

#: The manager's HIL_Ref periods (:class:`hil.running.manager.ExperimentManager`): a keep-alive,
#: and while a speed ramp runs; the ramp's is the busiest rate, used for the default decimation.
REF_PERIOD = 0.1
RAMP_PERIOD = 1e-3
RAMP_REF_RATE = 1.0 / RAMP_PERIOD
REF_RATE = 1.0 / REF_PERIOD


def frame_lengths() -> dict[str, tuple[int, int]]:
    """Message -> (frame ID, payload bytes), from the rig's DBC."""
    return {m.name: (m.frame_id, m.length) for m in load_db().messages}


def resolve_can(cfg: dict[str, Any]) -> None:
    """[can] layout and task_time from the board; [target] telemetry_every and [bench]
    truth_every, when not given, the smallest decimation that fits (:func:`dbc.budget.fitting_every`)."""
    from firmware_model.boards import get_board

    board = get_board(cfg["board"])
    c = cfg["can"]
    if c["layout"] is BOARD_DEFAULT:
        c["layout"] = board.can_layout
    if c["task_time"] is BOARD_DEFAULT:
        c["task_time"] = board.task_time
    t, b = cfg["target"], cfg["bench"]
    if t["telemetry_every"] is BOARD_DEFAULT or b["truth_every"] is BOARD_DEFAULT:
        every = fitting_every(get_layout(c["layout"]), frame_lengths(), board.f_s, task_time=c["task_time"],
                              logging=c["logging"], ref_rate=RAMP_REF_RATE, **xcp_rates(cfg))
        if t["telemetry_every"] is BOARD_DEFAULT:
            t["telemetry_every"] = every
        if b["truth_every"] is BOARD_DEFAULT:
            b["truth_every"] = every


def run_budget(cfg: dict[str, Any], ramps: bool, wall: bool = False, layout: CanLayout | None = None) -> Budget:
    """The budget of a resolved configuration (``ramps``: the schedule has speed ramps), on its
    layout or on ``layout``."""
    from firmware_model.boards import get_board

    board = get_board(cfg["board"])
    c = cfg["can"]
    return budget(layout or get_layout(c["layout"]), frame_lengths(), board.f_s, task_time=c["task_time"],
                  telemetry_every=cfg["target"]["telemetry_every"], truth_every=cfg["bench"]["truth_every"],
                  logging=c["logging"], ref_rate=RAMP_REF_RATE if ramps else REF_RATE, wall=wall,
                  **xcp_rates(cfg))


def xcp_rates(cfg: dict[str, Any]) -> dict[str, float]:
    """The XCP traffic the budget reserves (``[xcp]``): none when XCP is off."""
    x = cfg.get("xcp", {})
    if not x.get("enabled"):
        return {}
    return {"xcp_dto_rate": float(x["dto_rate"]), "xcp_cmd_rate": float(x["cmd_rate"]), "xcp_fd": bool(x["fd"])}
