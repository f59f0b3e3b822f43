"""Loss accounting of a cross-process run: every frame the nodes sent against the trace.

Each node process counts the frames it sends, per frame ID (:meth:`NodeProcess.open_bus`), and
sends nothing before the manager's socket is open (``--wait-logger``); the manager records
until each peer has written its results (after its last frame). So a frame the nodes sent and
the trace lacks is a frame the logger lost (its socket buffer overflowed, the kernel dropped
it), and it is counted here per ID, exactly. Frames in the trace that no node of the rig sent
(``cansend`` on the same interface, a foreign node) are counted apart, not as loss. On
SocketCAN the kernel's own drop counter of the logger's socket (``SO_RXQ_OVFL``,
:mod:`hil.interfaces.rxqovfl`) is reported beside it.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import Any


def frame_accounting(sent_by_role: Mapping[str, Mapping[str, int] | None], recorded: Mapping[int, int],
                     names: Mapping[int, str], kernel_drops: int | None = None) -> dict[str, Any]:
    """The ``frame_loss`` section of metrics.json.

    ``sent_by_role``: each node's ``frames_sent`` (frame ID as text -> count; None where the
    node's results are missing); ``recorded``: frame ID -> frames in the trace."""
    missing = sorted(r for r, d in sent_by_role.items() if d is None)
    sent: Counter = Counter()
    for d in sent_by_role.values():
        for k, v in (d or {}).items():
            sent[int(k)] += int(v)
    name = lambda i: names.get(i, f"0x{i:03X}")  # noqa: E731
    lost = {i: sent[i] - recorded.get(i, 0) for i in sorted(sent) if sent[i] > recorded.get(i, 0)}
    foreign = {i: recorded[i] - sent.get(i, 0) for i in sorted(recorded) if recorded[i] > sent.get(i, 0)}
    out: dict[str, Any] = {
        "complete": None if missing else not lost and not kernel_drops,
        "frames_sent": sum(sent.values()), "frames_in_trace": sum(recorded.values()),
        "lost_total": sum(lost.values()), "lost": {name(i): n for i, n in lost.items()},
        "not_from_the_rig": {name(i): n for i, n in foreign.items()},
        "kernel_drops": kernel_drops}
    if missing:
        out["unknown"] = f"the frames sent by {', '.join(missing)} are unknown (its results are missing)"
    return out


def loss_line(acc: Mapping[str, Any]) -> str | None:
    """One warning line for a run whose trace is not complete (None if it is)."""
    if acc.get("complete") is not False:
        return acc.get("unknown")
    parts = [f"{n} {k}" for k, n in acc["lost"].items()]
    drops = acc.get("kernel_drops")
    more = f"; the kernel dropped {drops} on the logger's socket" if drops else ""
    return (f"the trace lost {acc['lost_total']} of {acc['frames_sent']} frames sent "
            f"({', '.join(parts) or 'none by ID'}){more}")
