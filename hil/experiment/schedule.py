"""The arrays of tables of an experiment: the time-tagged ``[[schedule]]`` (references,
ramps, parameter changes) and the ``[[faults]]`` injected on the wire, validated entry by
entry against a validated configuration (for its duration)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from hil.errors import ExperimentError
from hil.experiment.keys import FAULT_KEYS, FRAME_FAULTS, PARAMS, SCHEDULE_KEYS
from hil.experiment.schema import Num
from hil.experiment.schema import kind as toml_kind


@dataclass
class ScheduleEntry:
    """One time-tagged change: references (mode, speed, flux, load), a speed ramp, parameters."""

    t: float
    mode: str | None = None
    speed: float | None = None
    flux: float | None = None
    load: float | None = None
    ramp: float = 0.0
    param: dict[str, float] = field(default_factory=dict)
    note: str = ""


FLOAT32_MAX = 3.4028234663852886e38


def param_rule(name: str) -> tuple[str, Any]:
    """What a parameter's value must be: (description, predicate)."""
    if name in ("ctrl.reset", "bench.reset"):
        return "1", (lambda v: v == 1.0)
    if name in ("fault.enc_line_loss", "fault.torque_dropout"):
        return "0 or 1", (lambda v: v in (0.0, 1.0))
    if name in ("fault.ia_offset", "fault.ib_offset", "fault.ia_drift", "fault.ib_drift"):
        return "a finite number", (lambda v: True)
    if name.startswith("ctrl.") or name == "fault.enc_glitch_rate":
        return ">= 0", (lambda v: v >= 0)
    return "> 0", (lambda v: v > 0)


def table_entries(raw: Any, section: str, keys: dict[str, Any], src: str, kind: Callable[[Any], str],
                  required: dict[str, str]) -> Iterator[tuple[int, str, dict[str, Any]]]:
    """(n, where, values) of an array of tables ([[section]]): each entry checked to be a
    table whose keys are all in ``keys``, to have the ``required`` keys (key -> what the error
    says) and each value checked by its key's checker; ``kind`` names a wrong value's type."""
    if not isinstance(raw, list):
        raise ExperimentError(f"{src}: {section}: expected an array of tables ([[{section}]]), "
                              f"got {kind(raw)}")
    for n, entry in enumerate(raw, 1):
        where = f"{section} #{n}"
        if not isinstance(entry, dict):
            raise ExperimentError(f"{src}: [{where}]: expected a table, got {kind(entry)}")
        unknown = [k for k in entry if k not in keys]
        if unknown:
            raise ExperimentError(f"{src}: [{where}] {unknown[0]}: unknown key (expected one of: "
                                  f"{', '.join(keys)})")
        for req, why in required.items():
            if req not in entry:
                raise ExperimentError(f"{src}: [{where}] {req}: {why}")
        vals: dict[str, Any] = {}
        for k, v in entry.items():
            try:
                vals[k] = keys[k].check(v)
            except ValueError as exc:
                raise ExperimentError(f"{src}: [{where}] {k}: {exc}") from None
        yield n, where, vals


# -- [[faults]] ----------------------------------------------------------------------------
def validate_faults(raw: Any, cfg: dict[str, Any], src: str) -> list[dict[str, Any]]:
    """[[faults]]: frame and node faults injected on the wire (hil/running/faults.py). Frame names are
    checked against the DBC when the rig starts."""
    out = []
    missing = "required key is missing"
    for _n, where, vals in table_entries(raw, "faults", FAULT_KEYS, src, toml_kind,
                                         {"kind": missing, "t": missing}):
        _check_fault(vals, cfg["duration"], f"{src}: [{where}]")
        out.append(vals)
    return out


def _check_fault(vals: dict[str, Any], duration: float, at: str) -> None:
    """The keys of one fault that go together (``at`` is the error's "file: [faults #n]")."""
    kind = vals["kind"]

    def bad(key: str, why: str) -> ExperimentError:
        return ExperimentError(f"{at} {key}: {why}")
    if vals["t"] > duration:
        raise bad("t", f"{vals['t']} s is after the end of the experiment (duration {duration} s)")
    if kind in FRAME_FAULTS:
        if "frame" not in vals:
            raise bad("frame", f"a {kind} fault needs the name of the frame it hits")
        if "node" in vals:
            raise bad("node", "a frame fault hits the frame's sender (from the DBC): leave node out")
        if "rate" in vals and vals.get("duration", 0.0) <= 0.0:
            raise bad("duration", "a fault with a rate needs the window it is active in (duration > 0)")
        if "rate" in vals and "count" in vals:
            raise bad("count", "give either count (consecutive frames) or rate (with duration), not both")
    else:
        if "node" not in vals:
            raise bad("node", f"a {kind} fault needs the node (bench, target or hil)")
        for k in ("frame", "rate", "count"):
            if k in vals:
                raise bad(k, f"not a key of a {kind} fault")
        if kind == "bus_off" and not vals.get("duration", 0.0) > 0.0:
            raise bad("duration", "a bus_off fault needs its duration (> 0 s)")
        if kind == "stop" and "duration" in vals:
            raise bad("duration", "a stopped node does not come back: leave duration out")
    if "delay" in vals and kind != "delay":
        raise bad("delay", f"only a delay fault has a delay, not a {kind} fault")
    if "bits" in vals and kind != "corrupt":
        raise bad("bits", f"only a corrupt fault flips bits, not a {kind} fault")


# -- [[schedule]] --------------------------------------------------------------------------
def validate_schedule(raw: Any, cfg: dict[str, Any], src: str) -> list[ScheduleEntry]:
    """[[schedule]]: the entries, each within the experiment and in time order."""
    out = []
    for _n, where, vals in table_entries(raw, "schedule", SCHEDULE_KEYS, src, lambda v: type(v).__name__,
                                         {"t": "required key is missing (time in s)"}):
        if vals["t"] > cfg["duration"]:
            raise ExperimentError(f"{src}: [{where}] t: {vals['t']} s is after the end of the "
                                  f"experiment (duration {cfg['duration']} s)")
        if vals.get("ramp", 0.0) > 0.0 and "speed" not in vals:
            raise ExperimentError(f"{src}: [{where}] ramp: a ramp needs a target speed in the same entry")
        vals["param"] = _params(vals.get("param", {}), f"{src}: [{where}]")
        out.append(ScheduleEntry(**vals))
    for n in range(1, len(out)):
        if out[n].t < out[n - 1].t:
            raise ExperimentError(f"{src}: [schedule #{n + 1}] t: entries must be in time order "
                                  f"({out[n].t} s comes after {out[n - 1].t} s)")
    return out


def _params(raw: dict[str, Any], at: str) -> dict[str, float]:
    """An entry's ``param`` table: known parameters with valid values (``at`` is the error's
    "file: [schedule #n]")."""
    flat: dict[str, Any] = {}
    for pk, pv in raw.items():
        if isinstance(pv, dict):     # TOML dotted keys: param.motor.R_s = 1.0
            flat.update({f"{pk}.{sk}": sv for sk, sv in pv.items()})
        else:
            flat[pk] = pv
    params = {}
    for pk, pv in flat.items():
        if pk not in PARAMS:
            raise ExperimentError(f"{at} param.{pk}: unknown parameter (expected one of: {', '.join(PARAMS)})")
        try:
            params[pk] = Num().check(pv)
        except ValueError as exc:
            raise ExperimentError(f"{at} param.{pk}: {exc}") from None
        expected, ok = param_rule(pk)
        if not ok(params[pk]):
            raise ExperimentError(f"{at} param.{pk}: expected {expected}, got {pv!r}")
        if abs(params[pk]) > FLOAT32_MAX:     # HIL_Param's Param_Value is a float32: it would saturate
            raise ExperimentError(f"{at} param.{pk}: {pv!r} does not fit HIL_Param's float32 Param_Value "
                                  f"(at most {FLOAT32_MAX:.6g} in magnitude)")
    return params
