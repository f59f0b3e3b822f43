"""The experiment manager and the trace recorder as a process of ``hil rig``.

It waits for the target and the bench to announce themselves (a datagram or a CAN frame sent
before a node listens is lost for it), sends the first ``LOOKAHEAD`` samples of the schedule,
then ``HIL_Status`` RUNNING; it keeps ``LOOKAHEAD`` samples ahead of the bench's measurements
(its heartbeats carry the horizon) and records every frame. It ends when the bench reports
DONE or its safe state, or when the bench is gone (no frame for ``HEARTBEAT_TIMEOUT`` s on the
wall clock; in lockstep its process exited, or silent for ``LOCKSTEP_SILENCE`` s).
"""

from __future__ import annotations

import json
import sys
import time

import can

from dbc.protocol import BenchState, ManagerState
from hil.errors import OutputError
from hil.interfaces.rxqovfl import DropWatch, watch_drops
from hil.running import handoff, nodes
from hil.running.node import (
    EXIT_DONE,
    EXIT_PEER_LOST,
    EXIT_STOPPED,
    EXIT_WRITE_ERROR,
    HEARTBEAT_TIMEOUT,
    LOOKAHEAD,
    MANAGER_BATCH,
    PWM_WAIT,
    NodeProcess,
    process_alive,
)
from hil.running.realtime import heap_frozen
from hil.traces.recorder import TRACE_FORMATS, TraceRecorder

_BENCH_ENDED = (BenchState.SAFE, BenchState.FAULT, BenchState.DONE)
FRAME_BYTES = 1024          # receive-buffer bytes a CAN FD frame takes in the kernel (skb truesize, measured)
FRAMES_PER_SAMPLE = 6       # at most, every node's frames of one sample together
MIN_LOOKAHEAD = 20          # samples: the references go ahead of their sample by at least this


def _lookahead(sock: DropWatch | None) -> int:
    """Samples the manager schedules ahead of the last measurement it has logged: LOOKAHEAD, or
    less where the logger's socket holds fewer frames than the bench could send in that time
    (half its capacity), so that the bench cannot outrun the logger."""
    if sock is None:
        return LOOKAHEAD
    fits = sock.rcvbuf // FRAME_BYTES // (2 * FRAMES_PER_SAMPLE)
    return max(MIN_LOOKAHEAD, min(LOOKAHEAD, fits))


class ManagerProcess(NodeProcess):
    role = "manager"

    def __init__(self, a, own: bool = True) -> None:
        super().__init__(a)
        self.n = self.plan.n
        # Its own frames back from the bus (``own``), for the trace; the bench's process, which
        # logs them as it sends them, does without.
        self.bus = self.open_bus(own=own)
        self.socket = watch_drops(self.bus, a.rx_buffer)
        self.lookahead = _lookahead(self.socket)
        self._drops_said = 0
        trace = self.dir / f"trace{TRACE_FORMATS[a.trace_format]}"
        # Small batches: while a batch is written nothing reads the socket, and a real bus's
        # socket queue holds a few hundred frames; the default 4096-frame batch overflowed it
        # (SocketCAN dropped ~100 frames at once in the vcan guest).
        self.rec = TraceRecorder(self.bus, self.codec, trace, a.trace_format, a.channel, batch=MANAGER_BATCH,
                                 store_dir=self.dir / handoff.TABLES_DIR)
        self.man = nodes.manager(self.plan, self.bus, self.codec, auto_start=False)
        (self.dir / "node-manager.listening").touch()     # the others may send (--wait-logger)
        self.ticked = -1
        self.announced = -1         # the horizon last said in a HIL_Status
        self.k_seen = -1
        self.unstalled = 0          # horizons moved on after a lost measurement (:meth:`_unstall`)
        self._unstalled_at = -1     # the measurement last seen when it did
        self.stats_extra: dict = {}         # written with the statistics (the logger's record, ...)
        meas = self.codec[self.plan.can.layout.meas]
        self._meas_id, self._bsts = meas.frame_id, self.codec["BENCH_Status"]
        self._seq_mask = (1 << meas.signal_bits(0)) - 1      # the measurement's Seq: 8 or 16 bits

    def tick_to(self, k_max: int) -> None:
        """Schedule up to sample ``k_max``; at the end of the schedule say so (the bench may run on)."""
        before = self.ticked
        while self.ticked < min(k_max, self.n - 1):
            self.ticked += 1
            self.man.tick(self.ticked)
        if self.ticked == self.n - 1 and before < self.n - 1 and self.man.state == ManagerState.RUNNING:
            self.man.send_status(self.ticked)
            self.announced = self.ticked
        elif (self.lookahead < 2 * self.man.status_every and self.man.state == ManagerState.RUNNING
              and self.ticked - self.announced >= max(1, self.lookahead // 2)):
            # a short look-ahead (a small socket buffer): the schedule's own heartbeats (every
            # status_every samples) come too seldom to carry the horizon; say it as it moves
            self.man.send_status(self.ticked)
            self.announced = self.ticked

    def _wait_peers(self) -> int:
        """0 once the target and the bench have announced themselves, else the exit code."""
        ids = {self.codec["TGT_Status"].frame_id, self.codec["BENCH_Status"].frame_id}
        present: set[int] = set()
        t0 = time.monotonic()
        while present != ids:
            if self.stopped or self.start_over(t0, "target", "bench"):
                code = EXIT_STOPPED if self.stopped else EXIT_PEER_LOST
                self.rec.close()
                self.bus.shutdown()
                self.write_stats({"exit": code, "frames": self.rec.frames,
                                  "frame_ids": {str(k): v for k, v in self.rec.frame_ids.items()}})
                return code
            msg = self.bus.recv(0.05)
            if msg is not None:
                self.rec.record(msg)
                if msg.arbitration_id in ids:
                    present.add(msg.arbitration_id)
        return 0

    def run(self) -> int:
        code = self._wait_peers()
        if code:
            return code
        self.tick_to(self.lookahead)        # prefill the schedule, then say RUNNING
        self.man.start(self.ticked)
        t0 = time.perf_counter()
        try:
            with heap_frozen():
                code = self._loop()
            self._drain_final()             # what is still in flight (the last duties, telemetry, statuses)
        except OutputError as exc:          # the trace cannot be written (a full disk): the run stops
            print(f"node manager: {exc}", file=sys.stderr)
            code = EXIT_WRITE_ERROR
        finally:
            self._finish(code, time.perf_counter() - t0)
        return code

    def _loop(self) -> int:
        last_frame = last_hb = checked = t0 = time.monotonic()
        from_bench = self.ids_of("BENCH_")
        while True:
            if self.stopped:
                return EXIT_STOPPED
            msg = self.bus.recv(0.05 if self.k_seen >= 0 else 0.01)
            now = time.monotonic()
            if self.k_seen < 0 and now - last_hb > 0.05:     # keep saying RUNNING until the bench starts
                self.man.send_status(self.ticked)
                last_hb = now
            if msg is not None and msg.arbitration_id in from_bench:
                last_frame = now
            if msg is None and self.lockstep and self.k_seen >= 0:
                self._unstall()
            if msg is None or now - checked >= 0.5:        # the bench's silence, not the bus's
                checked = now
                if self._bench_lost(now - last_frame, t0):
                    return self._bench_exit()
            if msg is not None and (code := self.on_frame(msg)) is not None:
                return code

    def _unstall(self) -> None:
        """Lockstep, the bus silent for 50 ms after the logger's socket dropped frames: the bench
        may be waiting for a horizon that its lost measurement frame would have moved, and nobody
        would send another (it stood until LOCKSTEP_SILENCE, 120 s, and ended in a timeout). The
        horizon moves on by the look-ahead (at most twice the look-ahead past the last
        measurement seen, once per measurement), and HIL_Status says so. Without drops the horizon
        follows the measurements alone, so a run without loss (the deterministic trace) never
        takes this path."""
        if (self.socket is None or not self.socket.drops or self.ticked >= self.n - 1
                or self.k_seen == self._unstalled_at):
            return      # once per measurement seen: a silence for another reason does not run away
        self._unstalled_at = self.k_seen
        if self.announced >= self.ticked:       # (else saying the horizon again is enough)
            self.tick_to(min(self.ticked + self.lookahead, self.k_seen + 2 * self.lookahead))
        if self.announced < self.ticked and self.man.state == ManagerState.RUNNING:
            self.man.send_status(self.ticked)
            self.announced = self.ticked
        self.unstalled += 1

    def on_frame(self, msg: can.Message) -> int | None:
        """Record one frame and :meth:`follow` it."""
        self.rec.record(msg)
        return self.follow(msg)

    def follow(self, msg: can.Message) -> int | None:
        """Follow the run: the bench's measurement moves the schedule on (``lookahead`` samples
        ahead of it); the bench's end state ends the run (its exit code)."""
        aid = msg.arbitration_id
        if aid == self._meas_id:
            seq = msg.data[0] if self._seq_mask == 0xFF else msg.data[0] | (msg.data[1] << 8)
            self.k_seen = seq if self.k_seen < 0 else self.k_seen + ((seq - self.k_seen) & self._seq_mask)
            if self.k_seen + self.lookahead > self.ticked:
                self.tick_to(self.k_seen + self.lookahead)   # its heartbeats carry the horizon
            if self.socket is not None and self.socket.drops != self._drops_said:
                self._say_drops()
        elif aid == self._bsts.frame_id:
            state = self._bsts.decode(msg.data).BenchSts_State
            if state in _BENCH_ENDED:
                return EXIT_DONE if state == BenchState.DONE else EXIT_PEER_LOST
        return None

    def _say_drops(self) -> None:
        """The kernel dropped frames on the logger's socket: say so now (once per second at most)."""
        now = time.monotonic()
        if now - getattr(self, "_said_at", -10.0) >= 1.0:
            print(f"hil rig: the logger's socket has dropped {self.socket.drops} frames so far "
                  f"(receive buffer {self.socket.rcvbuf} bytes)", file=sys.stderr, flush=True)
            self._said_at = now
            self._drops_said = self.socket.drops

    def _bench_lost(self, silent: float, t0: float) -> bool:
        """No frame from the bench for ``silent`` s: is it gone? Before it starts, as
        :meth:`NodeProcess.start_over` says; on the wall clock after HEARTBEAT_TIMEOUT; in lockstep
        when its process has exited or after LOCKSTEP_SILENCE (:meth:`NodeProcess.peer_gone`)."""
        if self.k_seen < 0:
            return self.start_over(t0, "bench")
        if not self.lockstep:
            return silent > HEARTBEAT_TIMEOUT
        return silent > PWM_WAIT and self.peer_gone("bench", silent)

    def _bench_exit(self) -> int:
        """The bench is silent and its process gone: DONE if it finished the run (its results say
        exit 0: its DONE heartbeat was lost on the way, and the loss accounting says so), else lost."""
        try:
            done = json.loads(handoff.stats_path(self.dir, "bench").read_text()).get("exit") == EXIT_DONE
        except (OSError, ValueError):
            done = False
        return EXIT_DONE if done else EXIT_PEER_LOST

    def _drain_final(self, keep=None, peers: tuple[str, ...] = ("bench", "target")) -> None:
        """Record until the bench and the target have said their last frame (:meth:`_peer_done`),
        then until the bus has been quiet for 0.2 s; at most 30 s in all, 5 s once stopped
        (SIGTERM / Ctrl-C: the others are stopping too, and the frames they have sent still belong
        in the trace)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < (5.0 if self.stopped else 30.0):
            if all(self._peer_done(r, time.monotonic() - t0) for r in peers):
                break
            msg = self.bus.recv(0.02)
            if msg is not None:
                (keep or self.rec.record)(msg)
        self._drain_quiet(0.2, 2.0, keep)

    def _drain_quiet(self, quiet: float, most: float, keep=None) -> None:
        """Record (or ``keep``) until the bus has been quiet for ``quiet`` s (at most ``most`` s:
        other traffic on the bus must not keep the logger open; stopped or not: a frame already
        sent is kept)."""
        keep = keep or self.rec.record
        end = time.monotonic() + most
        while time.monotonic() < end and (msg := self.bus.recv(quiet)) is not None:
            keep(msg)

    def _peer_done(self, role: str, waited: float) -> bool:
        """Whether a peer has said its last: its process has exited (its bus flushes what a slow
        receiver had not taken yet as it shuts down, after its results file is written); a node
        started by hand, once its results file is written or 1 s after the end."""
        pid = self.peer_pid(role)
        if pid is not None:
            return not process_alive(pid)
        return handoff.stats_path(self.dir, role).exists() or waited > 1.0

    def _finish(self, code: int, wall_s: float) -> None:
        self.man.finish(max(self.k_seen, 0), aborted=code != EXIT_DONE)
        self._drain_quiet(0.1, 1.0)     # its own last HIL_Status back (a real controller echoes at TX-complete)
        self.rec.close()
        try:
            self.rec.store.keep()   # the decoded rows stay in the run directory for the supervisor
        except OSError as exc:      # (the supervisor says the tables are missing)
            print(f"node manager: keeping the decoded rows: {exc}", file=sys.stderr)
        stats = self.rec.stats()
        stats.update({"exit": code, "frame_ids": {str(k): v for k, v in self.rec.frame_ids.items()},
                      "wall_s": wall_s, "samples_seen": self.k_seen + 1, "lookahead": self.lookahead,
                      "horizon_unstalled": self.unstalled})
        stats.update(self.stats_extra)
        if self.socket is not None:
            stats["logger_socket"] = self.socket.as_dict()
            stats["kernel_drops"] = self.socket.drops
        self.write_stats(stats)
        self.bus.shutdown()
