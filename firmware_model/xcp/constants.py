"""ASAM MCD-1 XCP 1.x: the command codes, packet identifiers and error codes the slave uses.

Values as the standard's protocol layer specification (part 2) defines them; names as there
(``CONNECT``, ``ERR_OUT_OF_RANGE``, ...), so that a trace or a log line reads like the
standard and like pyxcp's and CANape's traces.
"""

from __future__ import annotations

from enum import IntEnum


class Cmd(IntEnum):
    """Command codes (the CTO's first byte, master -> slave)."""

    CONNECT = 0xFF
    DISCONNECT = 0xFE
    GET_STATUS = 0xFD
    SYNCH = 0xFC
    GET_COMM_MODE_INFO = 0xFB
    GET_ID = 0xFA
    SET_REQUEST = 0xF9
    GET_SEED = 0xF8
    UNLOCK = 0xF7
    SET_MTA = 0xF6
    UPLOAD = 0xF5
    SHORT_UPLOAD = 0xF4
    BUILD_CHECKSUM = 0xF3
    TRANSPORT_LAYER_CMD = 0xF2
    USER_CMD = 0xF1
    DOWNLOAD = 0xF0
    DOWNLOAD_NEXT = 0xEF
    DOWNLOAD_MAX = 0xEE
    SHORT_DOWNLOAD = 0xED
    MODIFY_BITS = 0xEC
    SET_CAL_PAGE = 0xEB
    GET_CAL_PAGE = 0xEA
    GET_PAG_PROCESSOR_INFO = 0xE9
    GET_SEGMENT_INFO = 0xE8
    GET_PAGE_INFO = 0xE7
    SET_SEGMENT_MODE = 0xE6
    GET_SEGMENT_MODE = 0xE5
    COPY_CAL_PAGE = 0xE4
    CLEAR_DAQ_LIST = 0xE3
    SET_DAQ_PTR = 0xE2
    WRITE_DAQ = 0xE1
    SET_DAQ_LIST_MODE = 0xE0
    GET_DAQ_LIST_MODE = 0xDF
    START_STOP_DAQ_LIST = 0xDE
    START_STOP_SYNCH = 0xDD
    GET_DAQ_CLOCK = 0xDC
    READ_DAQ = 0xDB
    GET_DAQ_PROCESSOR_INFO = 0xDA
    GET_DAQ_RESOLUTION_INFO = 0xD9
    GET_DAQ_LIST_INFO = 0xD8
    GET_DAQ_EVENT_INFO = 0xD7
    FREE_DAQ = 0xD6
    ALLOC_DAQ = 0xD5
    ALLOC_ODT = 0xD4
    ALLOC_ODT_ENTRY = 0xD3


class Err(IntEnum):
    """Error codes (the second byte of an ERR packet)."""

    ERR_CMD_SYNCH = 0x00
    ERR_CMD_BUSY = 0x10
    ERR_DAQ_ACTIVE = 0x11
    ERR_PGM_ACTIVE = 0x12
    ERR_CMD_UNKNOWN = 0x20
    ERR_CMD_SYNTAX = 0x21
    ERR_OUT_OF_RANGE = 0x22
    ERR_WRITE_PROTECTED = 0x23
    ERR_ACCESS_DENIED = 0x24
    ERR_ACCESS_LOCKED = 0x25
    ERR_PAGE_NOT_VALID = 0x26
    ERR_MODE_NOT_VALID = 0x27
    ERR_SEGMENT_NOT_VALID = 0x28
    ERR_SEQUENCE = 0x29
    ERR_DAQ_CONFIG = 0x2A
    ERR_MEMORY_OVERFLOW = 0x30
    ERR_GENERIC = 0x31
    ERR_VERIFY = 0x32


# Packet identifiers of slave -> master packets (DAQ packets carry their ODT's PID, 0x00-0xFB).
PID_RES, PID_ERR, PID_EV, PID_SERV = 0xFF, 0xFE, 0xFD, 0xFC
MAX_ODT_PID = 0xFB

# CONNECT's RESOURCE byte: CAL/PAG (bit 0), DAQ (bit 2).
RESOURCE_CAL_PAG, RESOURCE_DAQ = 0x01, 0x04
# COMM_MODE_BASIC: byte order Intel (bit 0 = 0), address granularity BYTE (bits 1-2 = 0),
# COMM_MODE_OPTIONAL available (bit 7: GET_COMM_MODE_INFO answers).
COMM_MODE_BASIC = 0x80
# GET_STATUS's session status: STORE_CAL_REQ .. DAQ_RUNNING (bit 6), RESUME (bit 7).
STATUS_DAQ_RUNNING = 0x40
# Event codes (EV packets).
EV_DAQ_OVERLOAD, EV_SESSION_TERMINATED = 0x01, 0x07

# SET_DAQ_LIST_MODE mode bits.
MODE_ALTERNATING, MODE_DIRECTION_STIM, MODE_TIMESTAMP, MODE_PID_OFF = 0x01, 0x02, 0x10, 0x20
# GET_DAQ_LIST_MODE's current mode bits beyond those: SELECTED (bit 0), RUNNING (bit 6).
LIST_SELECTED, LIST_RUNNING = 0x01, 0x40

# GET_DAQ_PROCESSOR_INFO: DAQ_PROPERTIES (dynamic config bit 0, prescaler bit 1, resume 2,
# bit-STIM 3, timestamps 4, PID_OFF 5, overload: none), DAQ_KEY_BYTE (absolute ODT numbers,
# address extension free, optimisation default).
DAQ_CONFIG_DYNAMIC, DAQ_PRESCALER, DAQ_TIMESTAMP_SUPPORTED = 0x01, 0x02, 0x10
DAQ_KEY_BYTE = 0x00
# GET_DAQ_RESOLUTION_INFO's TIMESTAMP_MODE: size (bits 0-2: 4 bytes = 4), fixed (bit 3),
# unit (bits 4-7: 3 = 1 us).
TIMESTAMP_SIZE_DWORD, TIMESTAMP_UNIT_1US = 4, 3
# GET_DAQ_EVENT_INFO: DAQ_EVENT_PROPERTIES (DAQ direction, bit 2); time units (1 us = 3,
# 100 us = 5, 1 ms = 6).
EVENT_DAQ = 0x04
UNIT_1US, UNIT_10US, UNIT_100US, UNIT_1MS = 3, 4, 5, 6

EPK_ADDRESS = 0x0003_0000      # the build's identifier (the A2L's EPK), read-only text
XCP_PROTOCOL_VERSION = 0x01     # XCP 1.x
XCP_TRANSPORT_VERSION = 0x01    # XCP on CAN 1.x


class XcpError(Exception):
    """A command refused with an XCP error code (the slave answers ERR with it)."""

    def __init__(self, code: Err) -> None:
        super().__init__(code.name)
        self.code = code
