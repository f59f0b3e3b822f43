"""The bench, the experiment's schedule and the trace logger in one process: ``hil rig`` and
``hil bench`` on the wall clock.

On two cores, three busy processes (bench, target, logger) take turns on the cores, and the
bench misses its deadlines whenever the logger has the core it wanted. Here the bench's process
holds the experiment manager and the recorder (:mod:`hil.running.node_manager`), as a real bench
computer logs beside its real-time loop:

- **One socket**, as one CAN controller, opened without echoes: the frames the process sends
  are logged and dispatched as it sends them (an echo would cost a receive and a Message each:
  measured, about 8 us a frame), so every frame crosses the OS once per process, not per node.
  On real hardware this logs a frame the driver took even if it never reached the wire (bus
  off, no acknowledgement); on vcan and hil_uds there is no such case.
- **The loop takes the frames** while it waits for each sample's deadline (:meth:`idle`): a
  frame is taken off the socket, handled by the bench (duties, references) and kept for the trace.
- **The trace is written after the loop**: a recorder's batch (BLF encoding and the decoded
  rows) costs about 400 us a call, more than any period's slack, and a writer thread would hold
  the interpreter that the loop needs (measured: the late samples tripled). So the loop keeps
  each frame raw in a spool (:class:`~hil.traces.spool.FrameSpool`: in memory, its full chunks
  written to disk by a helper thread; about 1.5 us a frame). When the bench has finished, the
  frames still in flight are taken into it too, and the recorder writes the trace from it (a few
  microseconds a frame; ``node-manager.writing`` tells the supervisor to wait; the run's end
  says how long it took).

The two parts count their own frames sent and write their own results (``node-bench.json``,
``node-manager.json``): for the supervisor and the loss accounting it is the run of three nodes.
"""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path

import can

from dbc.protocol import BenchFault
from hil.errors import OutputError
from hil.running.node import EXIT_PEER_LOST, EXIT_STOPPED, EXIT_WRITE_ERROR
from hil.running.node_bench import BENCH_READS, BenchProcess
from hil.running.node_manager import ManagerProcess
from hil.running.realtime import collector_off, heap_frozen
from hil.traces.spool import FrameSpool

SPIN_FIFO = 20e-6         # s: the same under SCHED_FIFO
SWITCH_INTERVAL = 20e-6   # s: how soon the spool's helper thread gives the interpreter back to the loop
SPIN_SHORT = 50e-6        # s: the last stretch before a deadline spun (sleeps end late by the timer slack)
SPOOL_DIR = "node-manager-spool"
WRITING = "node-manager.writing"    # exists while the trace is written after the loop
REPLAY_BATCH = 4096       # frames handed to the recorder at once after the loop


class BenchLoggerProcess:
    """Role ``bench+manager`` of :mod:`hil.running.node`: a :class:`ManagerProcess` and a
    :class:`BenchProcess` sharing one process, one socket and one loop."""

    role = "bench+manager"

    def __init__(self, a) -> None:
        self.a = a
        self.spool = FrameSpool(Path(a.dir) / SPOOL_DIR)        # taken in the loop, not yet recorded
        self.mgr = ManagerProcess(a, own=False)     # its socket, the recorder, the 'listening' flag
        self.mgr.rec.batch = REPLAY_BATCH   # nothing waits on the socket while the recorder writes
        # Own frames are stamped as sent, received ones as received (by the kernel on SocketCAN):
        # each batch in time order.
        self.mgr.rec.sort = True
        self.bench = BenchProcess(a, shared=self.mgr.bus)
        self.bench.idle = self.idle
        self.bench.take = self.take
        self.bench.receive = self._dispatch_safely
        self.bench.spin, self.bench.spin_yield = SPIN_SHORT, False
        self._bench_reads = frozenset(self.mgr.codec[n].frame_id for n in BENCH_READS)
        self._followed = frozenset((self.mgr._meas_id, self.mgr._bsts.frame_id))   # what moves the schedule
        # The frames this process sends are logged and dispatched as they are sent (a kernel echo
        # would cost a receive and a Message each: measured, about 8 us a frame).
        self._keep_own = self._spool_own
        self.mgr.bus.send = self._sent(self.mgr.bus.send)
        self.bench.bus.send = self._sent(self.bench.bus.send)
        self.poll = bool(getattr(a, "poll", False))
        self.write_error: str | None = None
        self.logger_record: dict = {}
        self.realtime: dict = {}
        self.idle_s = 0.0       # s spent handling frames while waiting for the deadlines

    @property
    def stopped(self) -> bool:
        return self.bench.stopped

    def run(self) -> int:
        t0 = time.perf_counter()
        code = self._start()
        if code:
            return code
        b = self.bench
        b.node.send_timing = b.wall          # BENCH_Timing: the wall clock's jitter on the bus
        if str(self.realtime.get("scheduler", "")).startswith("fifo"):
            # Under SCHED_FIFO a sleep ends within microseconds, and a loop that never sleeps is
            # throttled by the kernel (sched_rt_runtime_us: 50 ms of every second): spin less.
            b.spin = SPIN_FIFO
        k, gc_record = 0, {}
        interval = sys.getswitchinterval()
        try:
            sys.setswitchinterval(SWITCH_INTERVAL)
            with collector_off(gc_record) if b.wall else heap_frozen():
                b.deadline = time.perf_counter()    # after the collection that precedes the loop
                k, code = b._loop()
        finally:
            sys.setswitchinterval(interval)
            self.logger_record["spooled_frames"] = len(self.spool)
            b.extra_stages["idle_dispatch"] = self.idle_s
            b.extra_stats = {"realtime": self.realtime, "logger": self.logger_record,
                             **({"gc": gc_record} if gc_record else {})}
            try:
                b._finish(code, k, time.perf_counter() - t0)
            finally:
                self._end(code, time.perf_counter() - t0)
        return EXIT_WRITE_ERROR if self.write_error else code

    def _start(self) -> int:
        """Both parts announce themselves; when the target's heartbeat has come the schedule is
        prefilled and RUNNING said; 0 once the bench has seen the manager RUNNING and the target."""
        b, m = self.bench, self.mgr
        if not b.wait_logger():
            return self._abort(EXIT_STOPPED if self.stopped else EXIT_PEER_LOST)
        tgt = m.codec["TGT_Status"].frame_id
        t0 = time.monotonic()
        last, running = 0.0, False
        while not (b.seen_target and b.seen_manager):
            if self.stopped or b.start_over(t0, "target"):
                return self._abort(EXIT_STOPPED if self.stopped else EXIT_PEER_LOST)
            if time.monotonic() - last > 0.05:
                b.node.send_status(0)
                if running:
                    m.man.send_status(m.ticked)
                last = time.monotonic()
            msg = m.bus.recv(0.01)
            if msg is not None:
                self._dispatch_safely(msg)
                if msg.arbitration_id == tgt and not running:
                    m.tick_to(m.lookahead)
                    m.man.start(m.ticked)
                    running = True
        (b.dir / "node-bench.started").touch()
        return 0

    def _abort(self, code: int) -> int:
        """No start: the bench says SAFE, the manager closes the trace; both write their results."""
        b = self.bench
        b.node.go_safe(BenchFault.STOPPED)
        try:
            b._finish(code, 0, 0.0)
        finally:
            self._end(code, 0.0)
        return code

    def _sent(self, send):
        """``send`` (a node's counted send), then the frame logged and dispatched as if received."""
        def sent(msg: can.Message, timeout: float | None = None) -> None:
            send(msg, timeout)
            self._keep_own(msg)
            aid = msg.arbitration_id
            if aid in self._followed:                       # the bench's measurement and status
                self.mgr.follow(msg)
            elif aid in self._bench_reads:                  # the manager's references for the bench
                self.bench.handle(msg)
        return sent

    def _spool_own(self, msg: can.Message) -> None:
        try:
            self.spool.append(msg, time.time(), False)
        except OSError as exc:
            self._spool_failed(exc)

    def _record_own(self, msg: can.Message) -> None:
        """After the loop: own frames straight to the recorder (the spool is written)."""
        m = can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                        is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, dlc=msg.dlc, data=bytes(msg.data),
                        is_rx=False, check=False)
        self.mgr.rec.record(m)

    def dispatch(self, msg: can.Message) -> None:
        """A frame off the shared socket (never one of this process's: no echoes): spooled for the
        trace, handled by the bench if it reads it."""
        self.spool.append(msg)
        if msg.arbitration_id in self._bench_reads:
            self.bench.handle(msg)

    def _dispatch_safely(self, msg: can.Message) -> None:
        try:
            self.dispatch(msg)
        except OSError as exc:
            self._spool_failed(exc)
            self.bench.node.go_safe(BenchFault.STOPPED)     # (lockstep: nothing else would stop it)

    def _keep_late(self, msg: can.Message) -> None:
        """A frame after the spool failed: into the chunk in memory while it has room, else counted
        as not written (never dropped silently)."""
        try:
            self.spool.append(msg)
        except OSError:
            self.mgr.rec.unwritten += 1

    def take(self) -> None:
        """Before a sample: what came during the last spin."""
        recv, dispatch = self.mgr.bus.recv, self._dispatch_safely
        while (msg := recv(0.0)) is not None:
            dispatch(msg)

    def idle(self, until: float) -> bool:
        """Until ``until`` (the bench's wait before its deadline): take the frames as they come,
        sleeping in the socket's wait or (``poll``) polling it. True: stop (the spool failed)."""
        recv, dispatch, clock = self.mgr.bus.recv, self._dispatch_safely, time.perf_counter
        spent = 0.0
        if self.poll:
            while clock() < until:
                if (msg := recv(0.0)) is not None:
                    t = clock()
                    dispatch(msg)
                    spent += clock() - t
        else:
            while (left := until - clock()) > 0 and (msg := recv(left)) is not None:
                t = clock()
                dispatch(msg)
                spent += clock() - t
        self.idle_s += spent
        if self.spool.failed is not None and self.write_error is None:
            self._spool_failed(self.spool.failed)
        return self.write_error is not None

    def _spool_failed(self, exc: OSError) -> None:
        """The spool cannot write its chunks (a full disk): said at once, and the run stops (the
        bench goes safe); what it holds in memory is still written to the trace, as far as the
        disk takes it."""
        if self.write_error is None:
            self.write_error = f"spooling the frames: {exc.filename or self.spool.dir}: {exc.strerror or exc}"
            print(f"node bench+manager: {self.write_error}", file=sys.stderr)

    def _end(self, code: int, wall_s: float) -> None:
        """After the bench's last sample: the frames still in flight into the spool (until the peers
        have said their last), then the trace written from the spool, then closed. The supervisor
        waits while ``node-manager.writing`` exists."""
        m = self.mgr
        marker = m.dir / WRITING
        with contextlib.suppress(OSError):
            marker.touch()
        t, replayed = time.perf_counter(), 0
        try:
            # (no flush_tx_buffer here: it does not read, and a target flushing its own backlog to
            # this socket at the same time would wait for it in vain; the drain reads and flushes)
            # the bench: done, here; after a spool failure too (the frames in flight still fit the chunk in
            # memory, and the target's last ones come after the bench stopped: under load, a thousand)
            m._drain_final(keep=self._dispatch_safely if self.write_error is None else self._keep_late,
                           peers=("target",))
            for msgs in self.spool.replay(REPLAY_BATCH):
                for msg in msgs:
                    m.rec.record(msg)
                replayed += len(msgs)
            self._keep_own = self._record_own
            self.logger_record["trace_written_after_s"] = time.perf_counter() - t
        except (OutputError, OSError) as exc:
            self.write_error = self.write_error or str(exc)
            m.rec.unwritten += max(0, len(self.spool) - replayed - m.rec.pending)     # counted, not written
            self.spool.discard()
            self._keep_own = self._record_own
        m.stats_extra = {"logger": self.logger_record}
        if self.write_error:
            m.stats_extra["write_error"] = self.write_error
        try:
            m._finish(EXIT_WRITE_ERROR if self.write_error else code, wall_s)
        finally:
            with contextlib.suppress(OSError):
                marker.unlink()
