"""The target's XCP slave (ASAM MCD-1 XCP 1.x, on CAN): commands in, responses and DTOs out.

A plain object, as the algorithms are: :meth:`XcpSlave.command` takes one CTO's bytes and
returns the response packet (or None where the standard wants no answer: any command but
CONNECT while disconnected, an empty frame); :meth:`XcpSlave.sample` returns the DTOs of one
sample's events. The node (:mod:`firmware_model.target_node`) puts them on the bus.

Supported: CONNECT, DISCONNECT, GET_STATUS, SYNCH, GET_COMM_MODE_INFO, GET_ID, SET_MTA,
UPLOAD, SHORT_UPLOAD, DOWNLOAD, SHORT_DOWNLOAD, GET_CAL_PAGE and SET_CAL_PAGE (one segment, one
page: the RAM the task runs on), and dynamic DAQ: FREE_DAQ, ALLOC_DAQ,
ALLOC_ODT, ALLOC_ODT_ENTRY, SET_DAQ_PTR, WRITE_DAQ, SET_DAQ_LIST_MODE, GET_DAQ_LIST_MODE,
START_STOP_DAQ_LIST, START_STOP_SYNCH, GET_DAQ_CLOCK, GET_DAQ_PROCESSOR_INFO,
GET_DAQ_RESOLUTION_INFO, GET_DAQ_EVENT_INFO. Anything else is ``ERR_CMD_UNKNOWN``; a command
shorter than its parameters ``ERR_CMD_SYNTAX``; dynamic allocation out of its order FREE_DAQ,
ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY ``ERR_SEQUENCE``; a reconfiguration while DAQ runs
``ERR_DAQ_ACTIVE``; lists that would send more DTOs per second than the bus budget reserves
for XCP (``dto_rate``) ``ERR_DAQ_CONFIG`` at their start. No seed and key: the resources are
unprotected, as on a bench.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from firmware_model.xcp.constants import (
    COMM_MODE_BASIC,
    EPK_ADDRESS,
    PID_ERR,
    PID_RES,
    RESOURCE_CAL_PAG,
    RESOURCE_DAQ,
    STATUS_DAQ_RUNNING,
    XCP_PROTOCOL_VERSION,
    XCP_TRANSPORT_VERSION,
    Cmd,
    Err,
    XcpError,
)
from firmware_model.xcp.daq import DaqEngine, EventChannel
from firmware_model.xcp.daq_commands import DaqCommands
from firmware_model.xcp.memory import MemoryMap

_U16, _U32 = struct.Struct("<H"), struct.Struct("<I")
TEXT_BASE = 0xFFFF_0000         # where GET_ID and GET_DAQ_EVENT_INFO put their text for UPLOAD
DRIVER_VERSION = 0x10


class XcpSlave(DaqCommands):
    """One XCP slave over ``memory`` with the board's ``events``, at sample period ``T_s``.

    ``max_cto``/``max_dto``: 8 on classic CAN, up to 64 on CAN FD; ``dto_rate``: DTOs per second
    the bus budget reserves; ``ident``: GET_ID's ASCII text and A2L name (types 0 and 1); ``epk``:
    the build's identifier, readable at ``EPK_ADDRESS`` (the A2L's ADDR_EPK);
    ``on_write(sample, name, old, new)`` logs each accepted write."""

    #: The commands it serves (the others are ERR_CMD_UNKNOWN).
    SERVED = (Cmd.CONNECT, Cmd.DISCONNECT, Cmd.GET_STATUS, Cmd.SYNCH, Cmd.GET_COMM_MODE_INFO, Cmd.GET_ID, Cmd.SET_MTA,
              Cmd.UPLOAD, Cmd.SHORT_UPLOAD, Cmd.DOWNLOAD, Cmd.SHORT_DOWNLOAD, Cmd.FREE_DAQ, Cmd.ALLOC_DAQ,
              Cmd.ALLOC_ODT, Cmd.ALLOC_ODT_ENTRY, Cmd.SET_DAQ_PTR, Cmd.WRITE_DAQ, Cmd.SET_DAQ_LIST_MODE,
              Cmd.GET_DAQ_LIST_MODE, Cmd.START_STOP_DAQ_LIST, Cmd.START_STOP_SYNCH, Cmd.GET_DAQ_CLOCK,
              Cmd.GET_DAQ_PROCESSOR_INFO, Cmd.GET_DAQ_RESOLUTION_INFO, Cmd.GET_DAQ_EVENT_INFO, Cmd.GET_CAL_PAGE,
              Cmd.SET_CAL_PAGE)

    def __init__(self, memory: MemoryMap, events: tuple[EventChannel, ...], T_s: float, *, max_cto: int = 8,
                 max_dto: int = 8, dto_rate: float = 1000.0, ident: str = "hil_target", epk: str = "",
                 on_write: Callable[[int, str, float, float], None] | None = None) -> None:
        self.memory, self.events, self.T_s = memory, events, T_s
        self.max_cto, self.max_dto, self.dto_rate = max_cto, max_dto, dto_rate
        self.ident = ident
        self.epk = epk.encode("ascii")
        self.on_write = on_write
        self.daq = DaqEngine(events, max_dto)
        self.connected = False
        self.k = -1                 # the sample the task last ran (-1: none yet; the clock of writes)
        self.mta = 0
        self.text = b""
        self.alloc = 0              # dynamic allocation: 0 free, 1 lists, 2 ODTs, 3 entries
        self.ptr: tuple[int, int, int] | None = None
        self.counts: dict[str, int] = {"commands": 0, "ignored": 0, "errors": 0, "writes": 0, "writes_refused": 0,
                                       "daq_errors": 0}
        self.error_codes: dict[str, int] = {}
        self._handlers: dict[int, tuple[int, Callable[[bytes], bytes]]] = {
            Cmd.CONNECT: (2, self._connect), Cmd.DISCONNECT: (1, self._disconnect),
            Cmd.GET_STATUS: (1, self._status), Cmd.SYNCH: (1, self._synch),
            Cmd.GET_COMM_MODE_INFO: (1, self._comm_mode_info), Cmd.GET_ID: (2, self._get_id),
            Cmd.SET_MTA: (8, self._set_mta), Cmd.UPLOAD: (2, self._upload), Cmd.SHORT_UPLOAD: (8, self._short_upload),
            Cmd.DOWNLOAD: (2, self._download), Cmd.SHORT_DOWNLOAD: (8, self._short_download),
            Cmd.FREE_DAQ: (1, self._free_daq), Cmd.ALLOC_DAQ: (4, self._alloc_daq), Cmd.ALLOC_ODT: (5, self._alloc_odt),
            Cmd.ALLOC_ODT_ENTRY: (6, self._alloc_odt_entry), Cmd.SET_DAQ_PTR: (6, self._set_daq_ptr),
            Cmd.WRITE_DAQ: (8, self._write_daq), Cmd.SET_DAQ_LIST_MODE: (8, self._set_daq_list_mode),
            Cmd.GET_DAQ_LIST_MODE: (4, self._get_daq_list_mode),
            Cmd.START_STOP_DAQ_LIST: (4, self._start_stop_daq_list),
            Cmd.START_STOP_SYNCH: (2, self._start_stop_synch), Cmd.GET_DAQ_CLOCK: (1, self._daq_clock),
            Cmd.GET_DAQ_PROCESSOR_INFO: (1, self._processor_info),
            Cmd.GET_DAQ_RESOLUTION_INFO: (1, self._resolution_info),
            Cmd.GET_DAQ_EVENT_INFO: (4, self._event_info),
            Cmd.GET_CAL_PAGE: (3, self._get_cal_page), Cmd.SET_CAL_PAGE: (4, self._set_cal_page),
        }

    # -- the two entry points ----------------------------------------------------------------
    def command(self, data: bytes) -> bytes | None:
        """The response packet to one command CTO (unpadded), or None: no response."""
        if not data:
            self.counts["ignored"] += 1
            return None
        code = data[0]
        if not self.connected and code != Cmd.CONNECT:
            self.counts["ignored"] += 1       # a disconnected slave answers CONNECT only
            return None
        self.counts["commands"] += 1
        h = self._handlers.get(code)
        try:
            if h is None:
                raise XcpError(Err.ERR_CMD_UNKNOWN)
            if len(data) < h[0]:
                raise XcpError(Err.ERR_CMD_SYNTAX)
            return h[1](data)
        except XcpError as e:
            code = e.code
        except Exception:           # a fault of the slave's own: an answer, never a stopped task
            code = Err.ERR_GENERIC
        self.counts["errors"] += 1
        name = Err(code).name
        self.error_codes[name] = self.error_codes.get(name, 0) + 1
        return bytes((PID_ERR, code))

    def sample(self, k: int, out: list[bytes]) -> None:
        """After the task of sample ``k``: the DTOs of the events that fire now, into ``out``."""
        self.k = k
        if self.daq.running:
            try:
                self.daq.sample(k, self.T_s, out)
            except Exception:       # a read that fails: that event's DTOs are not sent, and counted
                self.counts["daq_errors"] += 1

    @property
    def daq_running(self) -> bool:
        return bool(self.daq.running)

    # -- session ---------------------------------------------------------------------------------
    def _connect(self, d: bytes) -> bytes:
        if d[1] not in (0, 1):
            raise XcpError(Err.ERR_OUT_OF_RANGE)
        self.connected = True
        return bytes((PID_RES, RESOURCE_CAL_PAG | RESOURCE_DAQ, COMM_MODE_BASIC, self.max_cto)) + \
            _U16.pack(self.max_dto) + bytes((XCP_PROTOCOL_VERSION, XCP_TRANSPORT_VERSION))

    def _disconnect(self, d: bytes) -> bytes:
        """Back to DISCONNECTED: DAQ stopped and freed (no RESUME mode), the MTA reset."""
        self._stop_all()
        self.daq.lists.clear()
        self.daq.update()
        self.alloc, self.ptr, self.mta = 0, None, 0
        self.connected = False
        return bytes((PID_RES,))

    def _status(self, d: bytes) -> bytes:
        return bytes((PID_RES, STATUS_DAQ_RUNNING if self.daq.running else 0, 0, 0)) + _U16.pack(0)

    def _synch(self, d: bytes) -> bytes:
        raise XcpError(Err.ERR_CMD_SYNCH)

    def _comm_mode_info(self, d: bytes) -> bytes:
        return bytes((PID_RES, 0, 0, 0, 0, 0, 0, DRIVER_VERSION))

    def _get_id(self, d: bytes) -> bytes:
        if d[1] not in (0, 1):
            raise XcpError(Err.ERR_OUT_OF_RANGE)
        self._put_text(self.ident.encode("ascii"))
        return bytes((PID_RES, 0, 0, 0)) + _U32.pack(len(self.text))

    def _put_text(self, text: bytes) -> None:
        self.text = text
        self.mta = TEXT_BASE

    # -- calibration pages: one page (0), RAM, the one the task uses and XCP reaches ----------------
    def _get_cal_page(self, d: bytes) -> bytes:
        if d[2] != 0:
            raise XcpError(Err.ERR_SEGMENT_NOT_VALID)
        return bytes((PID_RES, 0, 0, 0))

    def _set_cal_page(self, d: bytes) -> bytes:
        if d[2] != 0 and not d[1] & 0x80:       # bit 7 of the mode: all segments
            raise XcpError(Err.ERR_SEGMENT_NOT_VALID)
        if d[3] != 0:
            raise XcpError(Err.ERR_PAGE_NOT_VALID)
        return bytes((PID_RES,))

    # -- memory ----------------------------------------------------------------------------------
    def _in_text(self, address: int, n: int) -> bool:
        """Whether [address, address + n) touches the read-only text: the EPK, GET_ID's and the
        events' names (64 KiB from TEXT_BASE)."""
        end = address + n
        return any(lo < end and address < lo + size
                   for lo, size in ((TEXT_BASE, 0x10000), (EPK_ADDRESS, max(len(self.epk), 1))))

    def _read(self, address: int, n: int) -> bytes:
        if TEXT_BASE <= address and address + n <= TEXT_BASE + len(self.text):
            return self.text[address - TEXT_BASE:address - TEXT_BASE + n]
        if EPK_ADDRESS <= address and address + n <= EPK_ADDRESS + len(self.epk):
            return self.epk[address - EPK_ADDRESS:address - EPK_ADDRESS + n]
        got = self.memory.read(address, n)
        if got is None:
            raise XcpError(Err.ERR_ACCESS_DENIED)
        return got

    def _set_mta(self, d: bytes) -> bytes:
        self.mta = _U32.unpack_from(d, 4)[0]
        return bytes((PID_RES,))

    def _upload(self, d: bytes) -> bytes:
        n = d[1]
        if not 1 <= n <= self.max_cto - 1:
            raise XcpError(Err.ERR_OUT_OF_RANGE)     # no slave block mode
        data = self._read(self.mta, n)
        self.mta += n
        return bytes((PID_RES,)) + data

    def _short_upload(self, d: bytes) -> bytes:
        n = d[1]
        if not 1 <= n <= self.max_cto - 1:
            raise XcpError(Err.ERR_OUT_OF_RANGE)
        address = _U32.unpack_from(d, 4)[0]
        data = self._read(address, n)
        self.mta = address + n
        return bytes((PID_RES,)) + data

    def _download(self, d: bytes) -> bytes:
        n = d[1]
        if not 1 <= n <= self.max_cto - 2:
            raise XcpError(Err.ERR_OUT_OF_RANGE)     # no master block mode
        if len(d) < 2 + n:
            raise XcpError(Err.ERR_CMD_SYNTAX)
        self._write(self.mta, bytes(d[2:2 + n]))
        self.mta += n
        return bytes((PID_RES,))

    def _short_download(self, d: bytes) -> bytes:
        n = d[1]
        if not 1 <= n <= self.max_cto - 8:
            raise XcpError(Err.ERR_OUT_OF_RANGE)
        if len(d) < 8 + n:
            raise XcpError(Err.ERR_CMD_SYNTAX)
        address = _U32.unpack_from(d, 4)[0]
        self._write(address, bytes(d[8:8 + n]))
        self.mta = address + n
        return bytes((PID_RES,))

    def _write(self, address: int, data: bytes) -> None:
        if self._in_text(address, len(data)):
            raise XcpError(Err.ERR_WRITE_PROTECTED)       # the EPK, GET_ID's text: read-only
        why, plan = self.memory.plan_write(address, data)
        old = [v.value() for v, _ in plan]
        exact = [v.get() for v, _ in plan]       # (the values themselves, to set back, unrounded)
        if why is None:
            for j, (v, x) in enumerate(plan):
                if not v.set(x):   # type: ignore[misc]
                    why = "range"       # refused: the parameters set before it are set back
                    for (w, _), was in zip(plan[:j], exact, strict=False):
                        w.set(was)   # type: ignore[misc]
                    break
        if why is not None:
            self.counts["writes_refused"] += 1
            raise XcpError({"unmapped": Err.ERR_ACCESS_DENIED, "partial": Err.ERR_ACCESS_DENIED,
                            "read-only": Err.ERR_WRITE_PROTECTED, "range": Err.ERR_OUT_OF_RANGE}[why])
        for (v, _), was in zip(plan, old, strict=True):
            self.counts["writes"] += 1
            if self.on_write is not None:
                self.on_write(self.k + 1, v.name, was, v.value())

    def stats(self) -> dict[str, Any]:
        return {**self.counts, "error_codes": dict(self.error_codes), "dtos": self.daq.dtos,
                "connected": self.connected, "daq_lists": len(self.daq.lists),
                "daq_running": len(self.daq.running)}
