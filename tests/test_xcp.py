"""The target's XCP slave against ASAM MCD-1 XCP 1.x: command by command, DAQ, errors, fuzzing.

The commands' byte layouts are the standard's (part 2, protocol layer); the expected bytes below
are written from it, not from the slave's code. The clients (pyxcp, pya2ldb) are in
tests/test_xcp_clients.py.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_model.estimators.kernels import hgo_gains
from firmware_model.xcp.constants import EPK_ADDRESS, Cmd, Err
from firmware_model.xcp.daq import board_events
from firmware_model.xcp.slave import TEXT_BASE, XcpSlave
from firmware_model.xcp.target_map import target_memory
from hil import load_experiment
from hil.experiment.model import Experiment
from hil.running import nodes
from hil.running.plan import RunPlan

U32 = struct.Struct("<I")


def xcp_experiment(preset: str = "hgo_fig3_4", duration: float | None = None, target: dict | None = None,
                   **xcp) -> Experiment:
    """The preset with ``[xcp]`` enabled (and ``xcp``'s keys), ``[target]`` updated with ``target``."""
    d = load_experiment(preset).to_dict()
    d["xcp"] = {"enabled": True, **xcp}
    d["target"].update(target or {})
    e = Experiment.from_dict(d, f"<{preset} with [xcp]>")
    return e.truncated(duration) if duration else e


@pytest.fixture(scope="module")
def plan() -> RunPlan:
    return RunPlan.of(xcp_experiment())


def make(plan: RunPlan, mtu: int = 8, **kw):
    """A slave over a fresh application's map; ``mtu``: MAX_CTO = MAX_DTO (8: classic CAN, 64: CAN FD)."""
    app = nodes.application(plan)
    mem = target_memory(app)
    writes: list = []
    s = XcpSlave(mem, board_events(plan.T_s), plan.T_s, max_cto=mtu, max_dto=mtu, ident="hgo_fig3_4",
                 epk="hgo_fig3_4 0123456789ab", on_write=lambda *a: writes.append(a), **kw)
    return app, mem, s, writes


def cmd(s: XcpSlave, code: int, *params: int, data: bytes = b"") -> bytes | None:
    return s.command(bytes((code, *params)) + data)


def connected(plan: RunPlan, mtu: int = 8, **kw):
    app, mem, s, writes = make(plan, mtu, **kw)
    assert cmd(s, Cmd.CONNECT, 0) is not None
    return app, mem, s, writes


def set_mta(s: XcpSlave, address: int) -> bytes | None:
    return cmd(s, Cmd.SET_MTA, 0, 0, 0, data=U32.pack(address))


def err(code: Err) -> bytes:
    return bytes((0xFE, code))


def test_connect_says_resources_byte_order_and_packet_sizes(plan):
    _, _, s, _ = make(plan)
    # RES, RESOURCE (CAL/PAG | DAQ), COMM_MODE_BASIC (Intel, byte granularity, optional info),
    # MAX_CTO, MAX_DTO (WORD, Intel), protocol layer version 1, transport layer version 1
    assert cmd(s, Cmd.CONNECT, 0) == bytes((0xFF, 0x05, 0x80, 8, 8, 0, 1, 1))
    assert cmd(s, Cmd.GET_STATUS) == bytes((0xFF, 0, 0, 0, 0, 0))
    assert cmd(s, Cmd.GET_COMM_MODE_INFO)[0] == 0xFF


def test_a_disconnected_slave_answers_connect_only(plan):
    _, _, s, _ = make(plan)
    assert cmd(s, Cmd.GET_STATUS) is None and s.command(b"") is None
    assert cmd(s, Cmd.CONNECT, 0)[0] == 0xFF
    assert cmd(s, Cmd.DISCONNECT) == b"\xff"
    assert cmd(s, Cmd.SHORT_UPLOAD, 4, 0, 0, *U32.pack(0x10000)) is None
    assert s.counts["ignored"] == 3


def test_errors_are_the_standards(plan):
    app, mem, s, _ = connected(plan)
    theta = mem["hgo.theta"].address
    assert cmd(s, Cmd.SYNCH) == err(Err.ERR_CMD_SYNCH)
    assert cmd(s, 0xC0) == err(Err.ERR_CMD_UNKNOWN)
    assert cmd(s, Cmd.SET_MTA, 0, 0) == err(Err.ERR_CMD_SYNTAX)                 # truncated
    assert cmd(s, Cmd.UPLOAD, 8) == err(Err.ERR_OUT_OF_RANGE)                  # > MAX_CTO - 1: no block mode
    assert cmd(s, Cmd.SHORT_UPLOAD, 4, 0, 0, *U32.pack(0x5000)) == err(Err.ERR_ACCESS_DENIED)
    set_mta(s, mem["meas.i_alpha"].address)
    assert cmd(s, Cmd.DOWNLOAD, 4, data=struct.pack("<f", 1.0)) == err(Err.ERR_WRITE_PROTECTED)
    set_mta(s, theta)
    assert cmd(s, Cmd.DOWNLOAD, 4, data=struct.pack("<f", 2e4)) == err(Err.ERR_OUT_OF_RANGE)
    assert cmd(s, Cmd.DOWNLOAD, 4, data=struct.pack("<f", math.nan)) == err(Err.ERR_OUT_OF_RANGE)
    assert cmd(s, Cmd.DOWNLOAD, 2, data=b"\0\0") == err(Err.ERR_ACCESS_DENIED)      # half a parameter
    assert cmd(s, Cmd.DOWNLOAD, 4, data=b"\0\0") == err(Err.ERR_CMD_SYNTAX)         # fewer bytes than it says
    assert app.estimators[0].theta == 20.0 and s.counts["writes"] == 0
    assert s.error_codes["ERR_OUT_OF_RANGE"] == 3


def test_reads_by_address_are_the_variables_values(plan):
    app, mem, s, _ = connected(plan)
    app.i_alpha, app.foc.i_q, app.state = 1.25, -0.5, 2
    for name, value in (("meas.i_alpha", 1.25), ("foc.i_q", -0.5), ("hgo.theta", 20.0)):
        got = cmd(s, Cmd.SHORT_UPLOAD, 4, 0, 0, *U32.pack(mem[name].address))
        assert got[0] == 0xFF and struct.unpack("<f", got[1:5])[0] == value
    got = cmd(s, Cmd.SHORT_UPLOAD, 1, 0, 0, *U32.pack(mem["task.state"].address))
    assert got == bytes((0xFF, 2))
    # UPLOAD goes on from the MTA: two floats in a row, across two variables
    set_mta(s, mem["meas.i_alpha"].address)
    a, b = cmd(s, Cmd.UPLOAD, 4), cmd(s, Cmd.UPLOAD, 4)
    assert struct.unpack("<f", a[1:])[0] == 1.25 and struct.unpack("<f", b[1:])[0] == app.i_beta


def test_identification_epk_and_clock(plan):
    _, _, s, _ = connected(plan)
    res = cmd(s, Cmd.GET_ID, 1)
    n = U32.unpack_from(res, 4)[0]
    text = b"".join(cmd(s, Cmd.UPLOAD, min(7, n - i))[1:] for i in range(0, n, 7))
    assert text == b"hgo_fig3_4" and s.mta == TEXT_BASE + n
    epk = cmd(s, Cmd.SHORT_UPLOAD, 7, 0, 0, *U32.pack(EPK_ADDRESS))
    assert epk[1:] == b"hgo_fig"
    s.sample(4000, [])
    assert U32.unpack_from(cmd(s, Cmd.GET_DAQ_CLOCK), 4)[0] == 1_000_000       # k T_s = 1 s in 1 us ticks


def test_a_download_retunes_the_estimator_and_is_logged(plan):
    app, mem, s, writes = connected(plan)
    hgo = app.estimators[0]
    s.sample(99, [])
    set_mta(s, mem["hgo.theta"].address)
    assert cmd(s, Cmd.DOWNLOAD, 4, data=struct.pack("<f", 40.0)) == b"\xff"
    assert hgo.theta == 40.0 and hgo.G == hgo_gains(40.0) and hgo.params.g1_1 == 120.0
    assert writes == [(100, "hgo.theta", 20.0, 40.0)]          # in force from the next sample
    set_mta(s, mem["ctrl.speed_kp"].address)
    assert cmd(s, Cmd.DOWNLOAD, 4, data=struct.pack("<f", 0.5)) == b"\xff"
    assert app.foc.pi_w.k_p == 0.5 and app.foc.pi_w.k_t == pytest.approx(app.foc.pi_w.k_i / 0.5)
    set_mta(s, mem["prot.i_trip"].address)
    assert cmd(s, Cmd.DOWNLOAD, 4, data=struct.pack("<f", 7.5)) == b"\xff"
    assert app.guard.cfg.i_trip == 7.5


def daq_setup(s: XcpSlave, mem, odts: list[list[str]], event: int, prescaler: int = 1, mode: int = 0x10) -> list:
    """One DAQ list, its ODTs holding these variables; returns the responses."""
    out = [cmd(s, Cmd.FREE_DAQ), cmd(s, Cmd.ALLOC_DAQ, 0, 1, 0), cmd(s, Cmd.ALLOC_ODT, 0, 0, 0, len(odts))]
    out += [cmd(s, Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, j, len(o)) for j, o in enumerate(odts)]
    for j, o in enumerate(odts):
        out.append(cmd(s, Cmd.SET_DAQ_PTR, 0, 0, 0, j, 0))
        for name in o:
            v = mem[name]
            out.append(cmd(s, Cmd.WRITE_DAQ, 0xFF, v.size, 0, data=U32.pack(v.address)))
    out.append(cmd(s, Cmd.SET_DAQ_LIST_MODE, mode, 0, 0, event, 0, prescaler, 0))
    out.append(cmd(s, Cmd.START_STOP_DAQ_LIST, 2, 0, 0))
    return out


def test_daq_sends_each_odt_with_its_pid_and_the_sample_clocks_timestamp(plan):
    app, mem, s, _ = connected(plan, mtu=64)
    events = [e.name for e in s.events]
    assert events == ["task", "1ms", "10ms"]
    r = daq_setup(s, mem, [["task.k"], ["meas.i_alpha"]], 1, prescaler=2)
    assert all(x == b"\xff" for x in r[:-1]) and r[-1] == b"\xff\x00"     # START_STOP_DAQ_LIST: RES, FIRST_PID
    assert cmd(s, Cmd.START_STOP_SYNCH, 1) == b"\xff"
    assert cmd(s, Cmd.GET_STATUS)[1] & 0x40              # DAQ running
    got: list[bytes] = []
    for k in range(0, 40):
        app.k, app.i_alpha = k, 0.1 * k
        s.sample(k, got)
    # the 1 ms event fires every 4 samples at 4 kHz, the prescaler 2 sends every other: k = 0, 8, 16, ...
    assert len(got) == 2 * 5
    for n, k in enumerate(range(0, 40, 8)):
        first, second = got[2 * n], got[2 * n + 1]
        assert first[0] == 0 and U32.unpack_from(first, 1)[0] == round(k * 250) and U32.unpack_from(first, 5)[0] == k
        assert second[0] == 1 and struct.unpack_from("<f", second, 1)[0] == pytest.approx(0.1 * k, rel=1e-6)
    assert cmd(s, Cmd.START_STOP_SYNCH, 0) == b"\xff" and not s.daq_running


def test_daq_errors_sequence_active_and_the_bus_budget(plan):
    _, mem, s, _ = connected(plan, dto_rate=2000.0)
    assert cmd(s, Cmd.ALLOC_ODT, 0, 0, 0, 1) == err(Err.ERR_SEQUENCE)             # before ALLOC_DAQ
    assert cmd(s, Cmd.WRITE_DAQ, 0xFF, 4, 0, *U32.pack(0x10000)) == err(Err.ERR_SEQUENCE)   # no DAQ pointer
    assert cmd(s, Cmd.ALLOC_DAQ, 0, 1, 0) == b"\xff"
    assert cmd(s, Cmd.ALLOC_DAQ, 0, 1, 0) == err(Err.ERR_SEQUENCE)                # twice without FREE_DAQ
    # 3 ODTs on the task's event at 4 kHz: 12 000 DTOs/s, over the 2000 the budget reserves
    r = daq_setup(s, mem, [["task.k"], ["meas.i_alpha"], ["meas.i_beta"]], 0, mode=0)
    assert all(x == b"\xff" for x in r[:-1]) and r[-1] == b"\xff\x00"
    assert cmd(s, Cmd.START_STOP_SYNCH, 1) == err(Err.ERR_DAQ_CONFIG) and not s.daq_running
    # an ODT holding more than a DTO: 4 bytes + the 4-byte timestamp + the PID in an 8-byte DTO
    r = daq_setup(s, mem, [["task.k"]], 2)
    assert r[-1] == err(Err.ERR_DAQ_CONFIG)
    assert cmd(s, Cmd.START_STOP_DAQ_LIST, 1, 0, 0) == err(Err.ERR_DAQ_CONFIG)
    r = daq_setup(s, mem, [["task.k"]], 2, mode=0)      # no timestamp: it fits
    assert cmd(s, Cmd.START_STOP_DAQ_LIST, 1, 0, 0) == b"\xff\x00" and s.daq_running
    assert cmd(s, Cmd.ALLOC_DAQ, 0, 1, 0) == err(Err.ERR_DAQ_ACTIVE)
    assert cmd(s, Cmd.WRITE_DAQ, 0xFF, 4, 0, *U32.pack(0x10000)) == err(Err.ERR_DAQ_ACTIVE)
    assert cmd(s, Cmd.SET_DAQ_LIST_MODE, 0x10, 0, 0, 1, 0, 1, 0) == err(Err.ERR_DAQ_ACTIVE)
    assert cmd(s, Cmd.WRITE_DAQ, 0xFF, 4, 0, *U32.pack(0x5000)) == err(Err.ERR_DAQ_ACTIVE)
    assert cmd(s, Cmd.FREE_DAQ) == b"\xff" and not s.daq_running


def test_daq_information_commands(plan):
    _, _, s, _ = connected(plan)
    p = cmd(s, Cmd.GET_DAQ_PROCESSOR_INFO)
    # DAQ_PROPERTIES: dynamic, prescaler, timestamps; MAX_DAQ, MAX_EVENT_CHANNEL, MIN_DAQ, DAQ_KEY_BYTE
    assert p == bytes((0xFF, 0x13, 64, 0, 3, 0, 0, 0))
    r = cmd(s, Cmd.GET_DAQ_RESOLUTION_INFO)
    # granularity 1, max ODT entry 7, STIM 1/0, timestamp mode: DWORD (4) | unit 1 us (3 << 4), ticks 1
    assert r == bytes((0xFF, 1, 7, 1, 0, 0x34, 1, 0))
    e = cmd(s, Cmd.GET_DAQ_EVENT_INFO, 0, 1, 0)
    assert e[:7] == bytes((0xFF, 0x04, 0xFF, 3, 1, 6, 128))     # "1ms": cycle 1, unit 1 ms
    assert cmd(s, Cmd.UPLOAD, 3) == b"\xff1ms"
    assert cmd(s, Cmd.GET_DAQ_EVENT_INFO, 0, 3, 0) == err(Err.ERR_OUT_OF_RANGE)


def test_one_calibration_page(plan):
    _, _, s, _ = connected(plan)
    assert cmd(s, Cmd.GET_CAL_PAGE, 1, 0) == bytes((0xFF, 0, 0, 0))
    assert cmd(s, Cmd.SET_CAL_PAGE, 0x83, 0, 0) == b"\xff"
    assert cmd(s, Cmd.SET_CAL_PAGE, 0x03, 0, 1) == err(Err.ERR_PAGE_NOT_VALID)
    assert cmd(s, Cmd.GET_CAL_PAGE, 1, 2) == err(Err.ERR_SEGMENT_NOT_VALID)


# -- fuzzing: whatever comes, an answer of the standard's kinds and a task that runs on -------------
CODES = [int(c) for c in Cmd]
command = st.one_of(
    st.binary(min_size=0, max_size=8),
    st.tuples(st.sampled_from(CODES), st.binary(min_size=0, max_size=7)).map(lambda t: bytes((t[0],)) + t[1]),
    st.tuples(st.sampled_from([Cmd.SHORT_UPLOAD, Cmd.SET_MTA]), st.integers(0, 8),
              st.sampled_from([0x10000, 0x10094, 0x20000, 0x20034, 0x30000, 0xFFFF0000, 0x5]),
              ).map(lambda t: bytes((t[0], t[1], 0, 0)) + U32.pack(t[2])),
)


def _step(app) -> tuple:
    app.step(2048, 2000, 100, 2048, 3000)
    return (app.d_a, app.d_b, app.d_c, app.enable, app.state, app.fault)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(command, min_size=1, max_size=30))
def test_fuzzed_commands_get_standard_answers_and_leave_the_task_alone(plan, seq):
    app, mem, s, writes = make(plan)
    ref = nodes.application(plan)
    app.set_reference(2, 30.0, 0.6, 0.0)
    ref.set_reference(2, 30.0, 0.6, 0.0)
    s.command(bytes((Cmd.CONNECT, 0)))
    for j, c in enumerate(seq):
        r = s.command(c)
        assert r is None or r[:1] == b"\xff" or (r[0] == 0xFE and r[1] in {int(e) for e in Err})
        assert r is None or len(r) <= s.max_cto
        out: list[bytes] = []
        s.sample(j, out)
        assert all(len(d) <= s.max_dto and d[0] <= 0xFB for d in out)
        if not writes:          # nothing accepted: the task computes what it computes without XCP
            assert _step(app) == _step(ref)
        else:
            _step(app)
    for v in mem.variables:     # whatever was accepted stayed within the parameters' limits
        if v.writable:
            assert v.lo <= v.value() <= v.hi or math.isinf(v.value()), v.name


MIN_LENGTH = {Cmd.CONNECT: 2, Cmd.GET_ID: 2, Cmd.SET_MTA: 8, Cmd.UPLOAD: 2, Cmd.SHORT_UPLOAD: 8, Cmd.DOWNLOAD: 2,
              Cmd.SHORT_DOWNLOAD: 8, Cmd.ALLOC_DAQ: 4, Cmd.ALLOC_ODT: 5, Cmd.ALLOC_ODT_ENTRY: 6,
              Cmd.SET_DAQ_PTR: 6, Cmd.WRITE_DAQ: 8, Cmd.SET_DAQ_LIST_MODE: 8, Cmd.GET_DAQ_LIST_MODE: 4,
              Cmd.START_STOP_DAQ_LIST: 4, Cmd.START_STOP_SYNCH: 2, Cmd.GET_DAQ_EVENT_INFO: 4,
              Cmd.GET_CAL_PAGE: 3, Cmd.SET_CAL_PAGE: 4}   # the standard's


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(sorted(MIN_LENGTH.items())), st.data())
def test_truncated_commands_are_syntax_errors(plan, code_len, data):
    code, n = code_len
    _, _, s, _ = connected(plan)
    cut = data.draw(st.integers(1, n - 1))
    body = data.draw(st.binary(min_size=cut - 1, max_size=cut - 1))
    assert s.command(bytes((code,)) + body) == err(Err.ERR_CMD_SYNTAX)
    assert set(MIN_LENGTH) <= set(XcpSlave.SERVED) == set(s._handlers)


@given(st.integers(0, 255).filter(lambda c: c not in {int(x) for x in XcpSlave.SERVED}), st.binary(max_size=7))
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_commands_not_served_are_unknown(plan, code, body):
    _, _, s, _ = connected(plan)
    assert s.command(bytes((code,)) + body) == err(Err.ERR_CMD_UNKNOWN)


ALLOC = [bytes((Cmd.FREE_DAQ,)), bytes((Cmd.ALLOC_DAQ, 0, 2, 0)), bytes((Cmd.ALLOC_ODT, 0, 0, 0, 2)),
         bytes((Cmd.ALLOC_ODT, 0, 1, 0, 1)), bytes((Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 0, 2)),
         bytes((Cmd.ALLOC_ODT_ENTRY, 0, 1, 0, 0, 1))]


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.permutations(range(len(ALLOC))))
def test_dynamic_allocation_out_of_order_is_a_sequence_error(plan, order):
    """FREE_DAQ, ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY in any order: each step before its
    predecessor (or an ALLOC_DAQ after ODTs) is ERR_SEQUENCE, else accepted (or out of range)."""
    _, _, s, _ = connected(plan)
    stage = 0       # 0 free, 1 lists, 2 ODTs, 3 entries (the standard's sequence)
    odts: set[int] = set()
    for j in order:
        c = ALLOC[j]
        r = s.command(c)
        if c[0] == Cmd.FREE_DAQ:
            assert r == b"\xff"
            stage, odts = 0, set()
        elif c[0] == Cmd.ALLOC_DAQ:
            assert r == (b"\xff" if stage == 0 else err(Err.ERR_SEQUENCE))
            stage = 1 if stage == 0 else stage
        elif c[0] == Cmd.ALLOC_ODT:
            assert r == (b"\xff" if stage in (1, 2) else err(Err.ERR_SEQUENCE))
            if stage in (1, 2):
                stage = 2
                odts.add(c[2])
        else:
            if stage not in (2, 3):
                assert r == err(Err.ERR_SEQUENCE)
            elif c[2] not in odts:
                assert r == err(Err.ERR_OUT_OF_RANGE)       # its list has no ODTs yet
            else:
                assert r == b"\xff"
                stage = 3


def test_values_beyond_float32_read_as_infinite_and_never_stop_the_task(plan):
    """A diverged estimate (theta = 5000 drives the HGO's speed to 1e48 in a few samples) reads
    as FLOAT32's infinity, by UPLOAD and by DAQ; struct would raise on it."""
    app, mem, s, _ = connected(plan, mtu=64)
    app.estimators[0].w_m_hat = -1.2e48
    addr = mem["hgo.w_m_hat"].address
    assert cmd(s, Cmd.SHORT_UPLOAD, 4, 0, 0, *U32.pack(addr)) == b"\xff" + struct.pack("<f", -math.inf)
    v = mem["hgo.w_m_hat"]
    r = daq_setup(s, mem, [["hgo.w_m_hat"]], 1)
    assert r[-1] == b"\xff\x00" and cmd(s, Cmd.START_STOP_SYNCH, 1) == b"\xff"
    out: list[bytes] = []
    s.sample(0, out)
    assert out and struct.unpack_from("<f", out[0], 5)[0] == -math.inf and v.value() == -math.inf
    assert s.counts["daq_errors"] == 0


def test_a_write_over_two_parameters_is_all_or_nothing(plan):
    app, mem, s, writes = connected(plan, mtu=64)
    kp, ki = mem["ctrl.speed_kp"], mem["ctrl.speed_ki"]
    assert ki.address == kp.address + 4
    k_p0, k_i0 = app.foc.pi_w.k_p, app.foc.pi_w.k_i
    ki.set = lambda v: False        # a setter that refuses (none of the shipped ones does)
    data = struct.pack("<ff", 0.5, 2.0)
    assert cmd(s, Cmd.SHORT_DOWNLOAD, 8, 0, 0, *U32.pack(kp.address), data=data) == err(Err.ERR_OUT_OF_RANGE)
    assert (app.foc.pi_w.k_p, app.foc.pi_w.k_i) == (k_p0, k_i0) and writes == []     # k_p set back
    assert cmd(s, Cmd.SHORT_DOWNLOAD, 8, 0, 0, *U32.pack(kp.address), data=struct.pack("<ff", 0.5, 1e10)) == \
        err(Err.ERR_OUT_OF_RANGE)       # speed_ki's limit: nothing set
    assert app.foc.pi_w.k_p == k_p0


def test_a2l_limits_are_writable_and_the_text_is_read_only(plan):
    """The limits the A2L prints are FLOAT32's (the slave compares with those): its own minimum is
    accepted. The EPK and GET_ID's text are write-protected."""
    plan_e = RunPlan.of(xcp_experiment("eckf_exp_fig7"))
    _, mem, s, _ = connected(plan_e)
    r = mem["eckf.R"]
    set_mta(s, r.address)
    assert cmd(s, Cmd.DOWNLOAD, 4, data=struct.pack("<f", r.lo)) == b"\xff"
    set_mta(s, EPK_ADDRESS)
    assert cmd(s, Cmd.DOWNLOAD, 2, data=b"xx") == err(Err.ERR_WRITE_PROTECTED)
    set_mta(s, TEXT_BASE)
    assert cmd(s, Cmd.DOWNLOAD, 2, data=b"xx") == err(Err.ERR_WRITE_PROTECTED)


def test_comm_mode_info_list_modes_and_disconnect(plan):
    _, mem, s, _ = connected(plan)
    # RES, reserved, COMM_MODE_OPTIONAL (no block modes), reserved, MAX_BS, MIN_ST, QUEUE_SIZE, driver version
    assert cmd(s, Cmd.GET_COMM_MODE_INFO) == bytes((0xFF, 0, 0, 0, 0, 0, 0, 0x10))
    daq_setup(s, mem, [["task.k"]], 2, mode=0)
    for bit in (0x01, 0x02, 0x08, 0x20):        # alternating, STIM, DTO counter, PID_OFF: not offered
        assert cmd(s, Cmd.SET_DAQ_LIST_MODE, bit, 0, 0, 1, 0, 1, 0) == err(Err.ERR_MODE_NOT_VALID)
    assert cmd(s, Cmd.GET_DAQ_LIST_MODE, 0, 0, 0)[:2] == bytes((0xFF, 0x01))      # selected
    assert cmd(s, Cmd.START_STOP_SYNCH, 1) == b"\xff" and s.daq_running
    assert cmd(s, Cmd.DISCONNECT) == b"\xff" and not s.daq_running and not s.daq.lists and s.mta == 0
    assert cmd(s, Cmd.CONNECT, 0)[0] == 0xFF and cmd(s, Cmd.ALLOC_ODT, 0, 0, 0, 1) == err(Err.ERR_SEQUENCE)


def test_event_cycles_fit_their_byte_for_any_period():
    from firmware_model.xcp.daq import UNITS
    for T_s in (100e-6, 250e-6, 333e-6, 1e-3, 0.05, 0.5):
        ev = board_events(T_s)[0]
        assert 1 <= ev.cycle <= 255 and abs(ev.cycle * UNITS[ev.unit] - T_s) <= 0.02 * T_s
    assert board_events(250e-6)[0].period == 250e-6
