"""XCP packets in a trace, in words: the command and its parameters, the response or error, the
DAQ packet's ODT (for ``hil decode``; the DBC decodes only the packet identifier)."""

from __future__ import annotations

import struct

from firmware_model.xcp.constants import MAX_ODT_PID, PID_ERR, PID_EV, PID_RES, PID_SERV, Cmd, Err

_U16, _U32 = struct.Struct("<H"), struct.Struct("<I")


def _cmd(d: bytes) -> str:
    try:
        name = Cmd(d[0]).name
    except ValueError:
        return f"unknown command 0x{d[0]:02X} {d[1:].hex()}"
    c = d[0]
    try:
        if c == Cmd.SET_MTA:
            return f"{name} 0x{_U32.unpack_from(d, 4)[0]:08X} ext={d[3]}"
        if c in (Cmd.UPLOAD, Cmd.DOWNLOAD):
            return f"{name} n={d[1]}" + (f" data={d[2:2 + d[1]].hex()}" if c == Cmd.DOWNLOAD else "")
        if c in (Cmd.SHORT_UPLOAD, Cmd.SHORT_DOWNLOAD):
            extra = f" data={d[8:8 + d[1]].hex()}" if c == Cmd.SHORT_DOWNLOAD else ""
            return f"{name} n={d[1]} at 0x{_U32.unpack_from(d, 4)[0]:08X}{extra}"
        if c == Cmd.WRITE_DAQ:
            return f"{name} size={d[2]} at 0x{_U32.unpack_from(d, 4)[0]:08X}"
        if c == Cmd.SET_DAQ_LIST_MODE:
            return (f"{name} list={_U16.unpack_from(d, 2)[0]} mode=0x{d[1]:02X} event={_U16.unpack_from(d, 4)[0]} "
                    f"prescaler={d[6]}")
        if c == Cmd.START_STOP_DAQ_LIST:
            return f"{name} {('stop', 'start', 'select')[d[1]] if d[1] < 3 else d[1]} list={_U16.unpack_from(d, 2)[0]}"
        if c == Cmd.START_STOP_SYNCH:
            return f"{name} {('stop all', 'start selected', 'stop selected')[d[1]] if d[1] < 3 else d[1]}"
    except (IndexError, struct.error):
        return f"{name} (truncated) {d[1:].hex()}"
    return f"{name} {d[1:].hex()}".rstrip()


def _res(d: bytes) -> str:
    pid = d[0]
    if pid == PID_RES:
        return f"RES {d[1:].hex()}".rstrip()
    if pid == PID_ERR:
        try:
            return f"ERR {Err(d[1]).name}" if len(d) > 1 else "ERR (truncated)"
        except ValueError:
            return f"ERR 0x{d[1]:02X}"
    if pid == PID_EV:
        return f"EV 0x{d[1]:02X}" if len(d) > 1 else "EV"
    if pid == PID_SERV:
        return f"SERV {d[1:].hex()}"
    return f"DAQ ODT {pid} {d[1:].hex()}" if pid <= MAX_ODT_PID else f"0x{pid:02X} {d[1:].hex()}"


def describe(message: str, data: bytes) -> str | None:
    """The packet in words for XCP_Cmd and XCP_Res (trailing CAN padding included), else None."""
    if not data:
        return None
    if message == "XCP_Cmd":
        return _cmd(bytes(data))
    if message == "XCP_Res":
        return _res(bytes(data))
    return None
