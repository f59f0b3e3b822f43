"""One rig node as an OS process on a named bus (started by ``hil rig``; see hil/running/multiproc.py).

    python -m hil.running.node {bench,target,manager,bench+manager} --dir RUN_DIR --interface IF
                       --channel CH [--clock lockstep|wall] [--trace-format blf|asc|log]
                       [--overrun count|queue|stop] [--max-overruns N] [--rx-buffer BYTES]
                       [--cpu N] [--fifo] [--poll] [--wait-logger]

On the wall clock the bench, the schedule and the logger are one process, ``bench+manager``
(:mod:`hil.running.node_bench_logger`); each process can be pinned to a core (``--cpu``), run
under SCHED_FIFO (``--fifo``) and poll its socket instead of sleeping in it (``--poll``), see
:mod:`hil.running.realtime`.

The experiment is ``RUN_DIR/experiment.json``; each node builds its part from the run plan
(:mod:`hil.running.nodes`, as ``hil run`` does) and hands its results back through
:mod:`hil.running.handoff`. The roles are in :mod:`hil.running.node_bench`,
:mod:`hil.running.node_target` and :mod:`hil.running.node_manager`. Protocol across processes (docs/can-matrix.md):

- start: the target and the bench announce themselves with their heartbeat; the manager
  sends the first ``LOOKAHEAD`` samples of the schedule and then ``HIL_Status`` RUNNING;
  the bench starts when it has seen the manager RUNNING and the target's heartbeat;
- lockstep: the bench sends its measurement frame of k (``BENCH_Adc``), integrates [t_k, t_k+1] with the duties of
  k-1 while the target computes, then waits for ``TGT_Pwm(k)`` (two processes busy at once);
  it never runs ahead of the manager's horizon (``HilSts_Sample``);
- wall clock: the bench paces the samples on the real clock (absolute deadlines, sleep then
  spin) and does not wait: duties that miss their period count as missing;
- end: the bench sends ``BENCH_Status`` DONE; the others finish and exit;
- faults, wall clock: no duties for ``pwm_timeout`` samples (at least ``WALL_PWM_TIMEOUT`` s) send
  the bench to SAFE (gates off) with a fault code; no frame for ``HEARTBEAT_TIMEOUT`` s makes the
  target go to SAFE (PWM off) and the manager close the trace;
- faults, lockstep: a lockstep run lives in virtual time, and a peer that a busy machine starves
  makes it slower, never makes it fault. A node that waits (for duties, for the schedule's
  horizon, for measurements, for any frame) looks every ``PWM_WAIT`` s at the peer's process
  (:meth:`NodeProcess.peer_gone`: its PID from ``node-pids.json``, which ``hil rig`` writes): a
  process that has exited is lost at once; a live one is waited for, up to ``LOCKSTEP_SILENCE``
  s of silence (a process stopped or hung that long is gone for any purpose);
- SIGTERM/SIGINT make a node go to its safe state, say so on the bus, and exit. Exit codes:
  0 done, 3 peer lost, 4 stopped, 5 the trace or the decoded rows could not be written; 1 an
  error (its traceback in ``node-ROLE.error`` in the run directory).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can

from dbc.codec import RigCodec
from hil.experiment import Experiment
from hil.running import handoff
from hil.running.plan import RunPlan

LOOKAHEAD = 200            # samples of schedule the manager sends ahead
PWM_WAIT = 2.0             # s, lockstep: how long the bench waits for the duties of a sample
WALL_PWM_TIMEOUT = 0.05    # s, wall clock: consecutive missing duties before the bench goes safe
HEARTBEAT_TIMEOUT = 2.0    # s, wall clock: no frame at all from the bench -> target safe, manager closes
LOCKSTEP_SILENCE = 120.0   # s, lockstep: how long a live peer may be silent before it counts as gone
START_TIMEOUT = 20.0       # s, peers must appear within this
RX_BUFFER = 4 << 20        # bytes: the logger's socket receive buffer asked for (SocketCAN)
MANAGER_BATCH = 256        # frames the manager's recorder writes at once (see node_manager)
EXIT_DONE, EXIT_PEER_LOST, EXIT_STOPPED, EXIT_WRITE_ERROR = 0, 3, 4, 5


class _Stop:
    """The stop flag of this process, set by SIGTERM / SIGINT."""

    flag = False

    @classmethod
    def on_signal(cls, signum: int, frame: object) -> None:
        cls.flag = True


def process_state(pid: int) -> str | None:
    """The state letter of process ``pid`` (``R``, ``S``, ``T``, ``Z`` for a zombie, ...), or None
    if there is no such process; ``?`` where only its existence can be told (no /proc)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 2:].split(" ", 1)[0]
    except FileNotFoundError:
        if Path("/proc/self/stat").exists():
            return None         # Linux: no such process
    except (OSError, ValueError):
        pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        pass
    return "?"


def process_alive(pid: int) -> bool:
    """Whether ``pid`` is a process that has not exited (a zombie has)."""
    state = process_state(pid)
    return state is not None and state not in ("Z", "X")


class SharedBus:
    """Another node's bus seen by a node of the same process (the bench beside the logger): the
    same socket, this node's own send counts, and no shutdown (the bus's owner closes it)."""

    def __init__(self, bus: can.BusABC, send: Callable[..., None]) -> None:
        self._bus = bus
        self.send = send

    def __getattr__(self, name: str):
        return getattr(self._bus, name)

    def shutdown(self) -> None:
        pass


class NodeProcess:
    """What every node process has: its arguments, the run plan, its bus and the stop flag
    (SIGTERM / SIGINT set it; the node goes to its safe state, says so on the bus, and exits)."""

    role = ""
    def __init__(self, a: argparse.Namespace) -> None:
        self.a = a
        #: what the OS granted this node (:func:`hil.running.realtime.apply`), written with its statistics
        self.realtime: dict = {}
        self.dir = Path(a.dir)
        d = json.loads((self.dir / "experiment.json").read_text())
        self.exp = Experiment.from_dict(d, d.get("name", "experiment"))
        self.codec = RigCodec()
        self.plan = RunPlan.of(self.exp, self.codec, emulated=False)

    def ids_of(self, prefix: str) -> frozenset[int]:
        """The frame IDs of the DBC messages whose names start with ``prefix`` (a node's: ``TGT_``,
        ``BENCH_``, ``HIL_``), by which a peer's frames are told apart for its liveness."""
        return frozenset(c.frame_id for n, c in self.codec.by_name.items() if n.startswith(prefix))

    def open_bus(self, own: bool = False, only: tuple[str, ...] | None = None) -> can.BusABC:
        """The node's bus; every frame it sends is counted per ID, which the run's loss accounting
        compares with the trace. The counts of the 11-bit IDs are in a file mapped in memory
        (:class:`hil.running.handoff.SentCounts`), counted before the send (and taken back if it
        raises): a node killed outright (SIGKILL) leaves the number of frames it handed to its bus,
        so the frames it still held (a backlog for a slow receiver) are counted lost; at most one
        more (a kill between the count and the send), and none of an ID of 2048 or more (the rig's
        IDs are all 11-bit). ``only``: the DBC messages this node reads; the others are filtered
        out before they reach it (SocketCAN's kernel filters; hil_uds's before a Message is built)."""
        filters = None if only is None else [
            {"can_id": self.codec[name].frame_id, "can_mask": 0x7FF, "extended": False} for name in only]
        bus = can.Bus(interface=self.a.interface, channel=self.a.channel, fd=True, receive_own_messages=own,
                      can_filters=filters)
        bus.uncounted_send = bus.send     # type: ignore[attr-defined]
        bus.send = self.counted(bus.send)      # type: ignore[method-assign]
        return bus

    def counted(self, send: Callable[..., None]) -> Callable[..., None]:
        """``send`` counting every frame per ID into this node's :class:`~hil.running.handoff.SentCounts`."""
        self._counts = handoff.SentCounts(self.dir, self.role)
        counts, wide = self._counts.slots, self._counts.wide
        n = len(counts)

        def counted(msg: can.Message, timeout: float | None = None) -> None:
            aid = msg.arbitration_id
            into = counts if aid < n else wide
            into[aid] += 1
            try:
                send(msg, timeout)
            except BaseException:
                into[aid] -= 1      # not on the bus
                raise

        return counted

    def wait_logger(self) -> bool:
        """With ``--wait-logger`` (``hil rig``): wait until the manager's socket is open
        (``node-manager.listening``) before the first frame, so that every frame this node sends
        can be in the trace and the loss accounting is exact. False if it does not come within
        START_TIMEOUT or the node is stopped."""
        if not getattr(self.a, "wait_logger", False):
            return True
        flag = self.dir / "node-manager.listening"
        t0 = time.monotonic()
        while not flag.exists():
            if self.stopped or self.start_over(t0, "manager"):
                return False
            time.sleep(0.01)
        return True

    @property
    def lockstep(self) -> bool:
        return getattr(self.a, "clock", "lockstep") == "lockstep"

    def peer_pid(self, role: str) -> int | None:
        """The PID of a peer node, from the ``node-pids.json`` that ``hil rig`` writes (None: a
        node started by hand, or not written yet)."""
        pids = getattr(self, "_pids", None)
        if pids is None:
            try:
                pids = json.loads((self.dir / "node-pids.json").read_text())
            except (OSError, ValueError):
                return None
            self._pids = pids
        pid = pids.get(role)
        return int(pid) if pid is not None else None

    def start_over(self, t0: float, *roles: str) -> bool:
        """Whether a start-up wait begun at ``t0`` for ``roles`` is over: on the wall clock after
        START_TIMEOUT; in lockstep after START_TIMEOUT only if one of the peers' processes has
        exited (or none is known), else after LOCKSTEP_SILENCE (a machine too busy to start a
        process in 20 s makes the start slower, not a fault)."""
        waited = time.monotonic() - t0
        if waited <= START_TIMEOUT:
            return False
        if not self.lockstep or waited >= LOCKSTEP_SILENCE:
            return True
        pids = [self.peer_pid(r) for r in roles]
        return any(p is None or not process_alive(p) for p in pids)

    def peer_gone(self, role: str, silent_for: float) -> bool:
        """Lockstep: whether the peer ``role``, silent for ``silent_for`` s, is gone: its process
        has exited, or it has been silent for ``LOCKSTEP_SILENCE`` s. A live but starved peer is
        waited for (a slow machine makes a lockstep run slower, never makes it fault)."""
        if silent_for >= LOCKSTEP_SILENCE:
            return True
        pid = self.peer_pid(role)
        return pid is not None and not process_alive(pid)

    @property
    def stopped(self) -> bool:
        """SIGTERM or SIGINT has come (handled from the process's start, before the node is built)."""
        return _Stop.flag

    def write_stats(self, stats: dict) -> None:
        if hasattr(self, "_counts"):
            stats["frames_sent"] = self._counts.as_dict()
        handoff.write_stats(self.dir, self.role, stats)

    def run(self) -> int:
        raise NotImplementedError


def _roles() -> dict[str, type[NodeProcess]]:
    from hil.running.node_bench import BenchProcess
    from hil.running.node_bench_logger import BenchLoggerProcess
    from hil.running.node_manager import ManagerProcess
    from hil.running.node_target import TargetProcess
    return {"bench": BenchProcess, "target": TargetProcess, "manager": ManagerProcess,
            "bench+manager": BenchLoggerProcess}


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m hil.running.node")
    ap.add_argument("role", choices=["bench", "target", "manager", "bench+manager"])
    ap.add_argument("--dir", required=True)
    ap.add_argument("--interface", required=True)
    ap.add_argument("--channel", required=True)
    ap.add_argument("--clock", choices=["lockstep", "wall"], default="lockstep")
    ap.add_argument("--trace-format", choices=["blf", "asc", "log"], default="blf")
    ap.add_argument("--overrun", choices=["count", "queue", "stop"], default="queue")
    ap.add_argument("--max-overruns", type=int, default=100)
    ap.add_argument("--rx-buffer", type=int, default=RX_BUFFER,
                    help="manager: the receive buffer of its socket, bytes (SocketCAN)")
    ap.add_argument("--cpu", type=int, default=None, help="wall clock: pin this node to this CPU")
    ap.add_argument("--fifo", action="store_true", help="wall clock: ask for SCHED_FIFO (the run says if refused)")
    ap.add_argument("--poll", action="store_true",
                    help="wall clock: poll the socket while waiting instead of sleeping (a core of its own)")
    ap.add_argument("--wait-logger", action="store_true",
                    help="send nothing before the manager's socket is open (hil rig: exact loss accounting)")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    signal.signal(signal.SIGTERM, _Stop.on_signal)
    signal.signal(signal.SIGINT, _Stop.on_signal)
    try:
        node = _roles()[a.role](a)
        if a.clock == "wall" or a.cpu is not None or a.fifo:
            from hil.running.realtime import apply
            node.realtime = apply(a.cpu, a.fifo)
            for m in node.realtime["messages"]:
                print(f"hil node {a.role}: {m}", file=sys.stderr, flush=True)
        if os.environ.get("HIL_NODE_PROFILE"):      # a cProfile of each node: RUN_DIR/node-ROLE.prof
            import cProfile
            prof = cProfile.Profile()
            try:
                return prof.runcall(node.run)
            finally:
                prof.dump_stats(str(Path(a.dir) / f"node-{a.role}.prof"))
        return node.run()
    except Exception as exc:     # one line for the user, the traceback in the run directory
        import traceback
        (Path(a.dir) / f"node-{a.role}.error").write_text(traceback.format_exc())
        print(f"hil node {a.role}: error: {type(exc).__name__}: {exc} (see node-{a.role}.error)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    # Run the canonical module's main: the role modules import hil.running.node, and its stop
    # flag must be the one the signal handlers set (not a second copy in __main__).
    from hil.running.node import main as _main
    sys.exit(_main())
