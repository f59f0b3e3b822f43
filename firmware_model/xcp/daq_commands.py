"""The DAQ commands of the XCP slave: dynamic allocation, list modes, start and stop, and the
DAQ processor's information (a mixin of :class:`~firmware_model.xcp.slave.XcpSlave`, which holds
the state: ``daq``, ``events``, ``T_s``, ``k``, ``alloc``, ``ptr``, ``memory``, ``dto_rate``)."""

from __future__ import annotations

import struct
from typing import Any

from firmware_model.xcp.constants import (
    DAQ_CONFIG_DYNAMIC,
    DAQ_KEY_BYTE,
    DAQ_PRESCALER,
    DAQ_TIMESTAMP_SUPPORTED,
    EVENT_DAQ,
    LIST_RUNNING,
    LIST_SELECTED,
    MAX_ODT_PID,
    PID_RES,
    TIMESTAMP_SIZE_DWORD,
    TIMESTAMP_UNIT_1US,
    Err,
    XcpError,
)
from firmware_model.xcp.daq import DaqList, Odt

_U16, _U32 = struct.Struct("<H"), struct.Struct("<I")
MAX_DAQ, MAX_ODT_ENTRIES = 64, 1024


class DaqCommands:
    daq: Any
    events: Any
    memory: Any
    T_s: float
    k: int
    alloc: int
    ptr: tuple[int, int, int] | None
    max_dto: int
    dto_rate: float

    # -- DAQ configuration -------------------------------------------------------------------------
    def _idle(self) -> None:
        if self.daq.running:
            raise XcpError(Err.ERR_DAQ_ACTIVE)

    def _list(self, n: int) -> DaqList:
        if not 0 <= n < len(self.daq.lists):
            raise XcpError(Err.ERR_OUT_OF_RANGE)
        return self.daq.lists[n]

    def _free_daq(self, d: bytes) -> bytes:
        self._stop_all()
        self.daq.lists.clear()
        self.alloc, self.ptr = 0, None
        return bytes((PID_RES,))

    def _alloc_daq(self, d: bytes) -> bytes:
        self._idle()
        if self.alloc != 0 or self.daq.lists:
            raise XcpError(Err.ERR_SEQUENCE)
        n = _U16.unpack_from(d, 2)[0]
        if n > MAX_DAQ:
            raise XcpError(Err.ERR_MEMORY_OVERFLOW)
        self.daq.lists = [DaqList([]) for _ in range(n)]
        self.alloc = 1
        return bytes((PID_RES,))

    def _alloc_odt(self, d: bytes) -> bytes:
        self._idle()
        if self.alloc not in (1, 2):
            raise XcpError(Err.ERR_SEQUENCE)
        dl = self._list(_U16.unpack_from(d, 2)[0])
        n = d[4]
        if sum(len(x.odts) for x in self.daq.lists) + n > MAX_ODT_PID + 1:
            raise XcpError(Err.ERR_MEMORY_OVERFLOW)
        dl.odts = [Odt() for _ in range(n)]
        self.daq.pids()
        self.alloc = 2
        return bytes((PID_RES,))

    def _alloc_odt_entry(self, d: bytes) -> bytes:
        self._idle()
        if self.alloc not in (2, 3):
            raise XcpError(Err.ERR_SEQUENCE)
        dl = self._list(_U16.unpack_from(d, 2)[0])
        j, n = d[4], d[5]
        if j >= len(dl.odts):
            raise XcpError(Err.ERR_OUT_OF_RANGE)
        total = sum(len(o.entries) for x in self.daq.lists for o in x.odts)
        if total + n > MAX_ODT_ENTRIES:
            raise XcpError(Err.ERR_MEMORY_OVERFLOW)
        dl.odts[j] = Odt([(0, 0, 0)] * n, [None] * n)   # type: ignore[list-item]
        self.alloc = 3
        return bytes((PID_RES,))

    def _set_daq_ptr(self, d: bytes) -> bytes:
        self._idle()
        dl = self._list(_U16.unpack_from(d, 2)[0])
        j, e = d[4], d[5]
        if j >= len(dl.odts) or e >= len(dl.odts[j].entries):
            raise XcpError(Err.ERR_OUT_OF_RANGE)
        self.ptr = (_U16.unpack_from(d, 2)[0], j, e)
        return bytes((PID_RES,))

    def _write_daq(self, d: bytes) -> bytes:
        self._idle()
        if self.ptr is None:
            raise XcpError(Err.ERR_SEQUENCE)
        bit, size, ext = d[1], d[2], d[3]
        address = _U32.unpack_from(d, 4)[0]
        n, j, e = self.ptr
        odt = self._list(n).odts[j]
        if e >= len(odt.entries):
            raise XcpError(Err.ERR_OUT_OF_RANGE)     # past the ODT's last entry
        if bit != 0xFF or not 1 <= size <= self.max_dto - 1:
            raise XcpError(Err.ERR_OUT_OF_RANGE)
        reader = self.memory.reader(address, size)
        if reader is None:
            raise XcpError(Err.ERR_ACCESS_DENIED)
        odt.entries[e] = (address, ext, size)
        odt.readers[e] = reader
        self.ptr = (n, j, e + 1)
        return bytes((PID_RES,))

    def _set_daq_list_mode(self, d: bytes) -> bytes:
        dl = self._list(_U16.unpack_from(d, 2)[0])
        if dl.running:
            raise XcpError(Err.ERR_DAQ_ACTIVE)
        mode, event, prescaler = d[1], _U16.unpack_from(d, 4)[0], d[6]
        if event >= len(self.events) or prescaler < 1:
            raise XcpError(Err.ERR_OUT_OF_RANGE)
        if mode & ~0x10 & 0xFF:
            raise XcpError(Err.ERR_MODE_NOT_VALID)     # timestamps only: no alternating, STIM, DTO counter, PID_OFF
        dl.mode, dl.event, dl.prescaler, dl.priority = mode, event, prescaler, d[7]
        return bytes((PID_RES,))

    def _get_daq_list_mode(self, d: bytes) -> bytes:
        dl = self._list(_U16.unpack_from(d, 2)[0])
        mode = dl.mode | (LIST_SELECTED if dl.selected else 0) | (LIST_RUNNING if dl.running else 0)
        return bytes((PID_RES, mode, 0, 0)) + _U16.pack(dl.event) + bytes((dl.prescaler, dl.priority))

    def _start_stop_daq_list(self, d: bytes) -> bytes:
        mode, n = d[1], _U16.unpack_from(d, 2)[0]
        dl = self._list(n)
        if mode > 2:
            raise XcpError(Err.ERR_MODE_NOT_VALID)
        if mode == 0:
            dl.running = dl.selected = False
        else:
            self._can_run(dl, start=mode == 1)
            if mode == 1:
                dl.running, dl.count = True, dl.prescaler - 1   # the first event sends
            else:
                dl.selected = True
        self.daq.update()
        return bytes((PID_RES, dl.first_pid))

    def _start_stop_synch(self, d: bytes) -> bytes:
        mode = d[1]
        if mode == 0:
            self._stop_all()
        elif mode in (1, 2):
            chosen = [x for x in self.daq.lists if x.selected]
            if mode == 1:
                for x in chosen:
                    self._can_run(x, start=True, others=chosen)
                for x in chosen:
                    x.running, x.count = True, x.prescaler - 1
            else:
                for x in chosen:
                    x.running = False
            for x in chosen:
                x.selected = False
            self.daq.update()
        else:
            raise XcpError(Err.ERR_MODE_NOT_VALID)
        return bytes((PID_RES,))

    def _can_run(self, dl: DaqList, start: bool, others: list[DaqList] | None = None) -> None:
        if not dl.odts or self.daq.check(dl) is not None:
            raise XcpError(Err.ERR_DAQ_CONFIG)
        if start:
            lists = {id(x): x for x in [*self.daq.running, *(others or []), dl]}
            if self.daq.rate(list(lists.values()), self.T_s) > self.dto_rate * (1 + 1e-9):
                raise XcpError(Err.ERR_DAQ_CONFIG)      # over the bus budget's reservation for XCP

    def _stop_all(self) -> None:
        for x in self.daq.lists:
            x.running = x.selected = False
        self.daq.update()

    # -- DAQ information ---------------------------------------------------------------------------
    def _daq_clock(self, d: bytes) -> bytes:
        return bytes((PID_RES, 0, 0, 0)) + _U32.pack(round(max(self.k, 0) * self.T_s * 1e6) & 0xFFFFFFFF)

    def _processor_info(self, d: bytes) -> bytes:
        props = DAQ_CONFIG_DYNAMIC | DAQ_PRESCALER | DAQ_TIMESTAMP_SUPPORTED
        return bytes((PID_RES, props)) + _U16.pack(MAX_DAQ) + _U16.pack(len(self.events)) + bytes((0, DAQ_KEY_BYTE))

    def _resolution_info(self, d: bytes) -> bytes:
        ts_mode = TIMESTAMP_SIZE_DWORD | (TIMESTAMP_UNIT_1US << 4)
        return bytes((PID_RES, 1, self.max_dto - 1, 1, 0, ts_mode)) + _U16.pack(1)

    def _event_info(self, d: bytes) -> bytes:
        n = _U16.unpack_from(d, 2)[0]
        if n >= len(self.events):
            raise XcpError(Err.ERR_OUT_OF_RANGE)
        ev = self.events[n]
        self._put_text(ev.name.encode("ascii"))
        return bytes((PID_RES, EVENT_DAQ, 0xFF, len(self.text), ev.cycle, ev.unit, ev.priority))
