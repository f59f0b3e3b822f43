"""The bench node: the plant wrapped with bus I/O; the time master of the lockstep.

Sample k: ``sample(k)`` reads the sensors at t_k = k T_s and sends ``BENCH_Meas`` (and
``BENCH_Truth``, and the heartbeat every 10 ms); ``advance(k)`` integrates the plant over
[t_k, t_k+1] with the duties of sample k-1 (the one-period computation delay of the
board: the duties computed from the samples of k are applied from t_k+1). A ``TGT_Pwm``
frame that has not arrived in time leaves the last duties in force; after
``pwm_timeout`` consecutive missing samples the bench switches the inverter gates off
(the motor coasts), reports the SAFE state and sends its heartbeat with the fault code
at once.

Every frame received goes through the end-to-end checks of :mod:`dbc.e2e` (length, CRC,
sequence counter): a frame that fails is discarded and counted. A ``TGT_Pwm`` frame that
passes but comes after the period it was for is counted as late and not used.
"""

from __future__ import annotations

import can

from dbc.codec import FrameDecodeError, RigCodec
from dbc.e2e import Protector, RxMonitor
from dbc.seq import PendingBySeq, seq_ahead
from host.bench import Bench

NODE_ID = 1   # Param_Node value of the bench
INIT, READY, RUNNING, SAFE, FAULT, DONE = 0, 1, 2, 3, 4, 5
FAULT_PWM_TIMEOUT = 1
FAULT_STOPPED = 2       # stopped by a signal (Ctrl-C, SIGTERM)
FAULT_TARGET_LOST = 3   # the target's heartbeat is gone (across processes)


class BenchNode:
    def __init__(self, bus: can.BusABC, codec: RigCodec, bench: Bench, *, truth_every: int = 1,
                 status_every: int | None = None, pwm_timeout: int = 10, t0: float = 0.0) -> None:
        self.bus = bus
        self.bench = bench
        self.T_s = bench.cfg.T_s
        self.t0 = t0
        self.truth_every = max(1, int(truth_every))
        self.status_every = status_every or max(1, round(0.01 / self.T_s))
        self.pwm_timeout = pwm_timeout
        meas, tru, sts = codec["BENCH_Meas"], codec["BENCH_Truth"], codec["BENCH_Status"]
        self._enc_meas, self._enc_tru, self._enc_sts = meas.encode, tru.encode, sts.encode
        self._pwm, self._ref, self._param = codec["TGT_Pwm"], codec["HIL_Ref"], codec["HIL_Param"]
        self._id_pwm, self._id_ref, self._id_param = (self._pwm.frame_id, self._ref.frame_id,
                                                      self._param.frame_id)
        #: The frame IDs :meth:`handle` acts on (for the bus's acceptance filter).
        self.rx_ids: tuple[int, ...] = (self._id_pwm, self._id_ref, self._id_param)

        def msg(c) -> can.Message:
            return can.Message(arbitration_id=c.frame_id, is_extended_id=False, is_fd=c.is_fd,
                               bitrate_switch=c.is_fd, dlc=c.length)
        self._meas_msg, self._tru_msg, self._sts_msg = msg(meas), msg(tru), msg(sts)
        self._protect_meas = Protector(meas.frame_id, meas.length).protect
        pwm, ref, par = self._pwm, self._ref, self._param
        self.rx = {c.name: RxMonitor(c.name, c.length, Protector(c.frame_id, c.length),
                                     timed=c is not pwm) for c in (pwm, ref, par)}
        self._rx_pwm, self._rx_ref, self._rx_param = (self.rx[pwm.name].check, self.rx[ref.name].check,
                                                      self.rx[par.name].check)
        tim = codec["BENCH_Timing"]
        self._enc_tim, self._tim_msg = tim.encode, msg(tim)
        # Real-time statistics (set by a wall-clock pacer; zero in lockstep virtual time).
        self.jitter_us = 0.0
        self.jitter_max_us = 0.0
        self.overruns = 0
        self.send_timing = False
        self.state = INIT
        self.fault = 0
        self.k = -1
        # Duties: the last received frame (seq, d_a, d_b, d_c, enable, brake, crc) and the active ones.
        self._next: tuple = (-1, 0.5, 0.5, 0.5, 0, 0.0, 0)
        self._active: tuple = self._next
        self.pwm_seen = False
        self.pwm_missing = 0        # consecutive
        self.pwm_missing_total = 0
        self.pwm_late = 0           # in sequence but after the period it was for
        self.bad_frames = 0
        self.params_refused = 0     # HIL_Param frames for the bench with an unknown ID or bad value
        self.safe_at: int | None = None     # sample of the SAFE transition
        self.pending = PendingBySeq()   # HIL_Ref / HIL_Param frames waiting for their sample

    def sample(self, k: int) -> None:
        """Sensors at t_k -> BENCH_Meas (+ BENCH_Truth, heartbeat)."""
        self.k = k
        if self.pending.items:
            for f in self.pending.due(k):
                self._apply(f)
        if self.state == INIT:
            self.state = RUNNING
        seq = k & 0xFFFF
        t = self.t0 + k * self.T_s
        b = self.bench
        if b.adc_delay:     # the sample-and-hold falls inside the period that starts now
            f = self._next if self._next[0] == (k - 1) & 0xFFFF else self._active
            b.set_adc_duties(f[1], f[2], f[3], 0 if self.state == SAFE else f[4])
        ia, ib, enc, torque, vdc = b.sample()
        m = self._meas_msg
        m.timestamp = t
        m.data = self._protect_meas(bytearray(self._enc_meas(seq, ia, ib, enc, torque, vdc, self.state, 0)))
        send = self.bus.send
        send(m)
        if k % self.truth_every == 0:
            tr = self._tru_msg
            tr.timestamp = t
            tr.data = bytearray(self._enc_tru(seq, *b.truth()))
            send(tr)
        if k % self.status_every == 0:
            s = self._sts_msg
            s.timestamp = t
            s.data = bytearray(self._enc_sts(seq, k & 0xFFFFFFFF, self.state, self.fault))
            send(s)
            if self.send_timing:
                m = self._tim_msg
                m.timestamp = t
                m.data = bytearray(self._enc_tim(seq, self.jitter_us, self.jitter_max_us, self.overruns))
                send(m)

    def advance(self, k: int) -> None:
        """Integrate the plant over [t_k, t_k+1] with the duties computed at k-1."""
        want = (k - 1) & 0xFFFF
        if self._next[0] == want:
            self._active = self._next
            self.pwm_missing = 0
        elif self.pwm_seen and k > 0:
            self.pwm_missing += 1
            self.pwm_missing_total += 1
            if self.pwm_missing >= self.pwm_timeout and self.state != SAFE:
                self.go_safe(FAULT_PWM_TIMEOUT)
        _, d_a, d_b, d_c, enable, brake, _crc = self._active
        if self.state == SAFE:
            enable = 0
        self.bench.advance(d_a, d_b, d_c, enable, brake)

    def stats(self) -> dict:
        return {"pwm_missing": self.pwm_missing_total, "pwm_late": self.pwm_late,
                "bad_frames": self.bad_frames, "params_refused": self.params_refused,
                "state": self.state, "fault": self.fault,
                "safe_at_sample": self.safe_at, "samples": self.k + 1,
                "rx": {name: {**m.c.as_dict(), "last_seq": m.last} for name, m in self.rx.items()},
                "plant": self.bench.stats()}

    def go_safe(self, fault: int, announce: bool = True) -> None:
        """Inverter gates off, motor coasts; latched. The heartbeat says so at once."""
        if self.state == SAFE:
            return
        self.state = SAFE
        self.fault = fault
        self.safe_at = self.k
        if announce:
            self.send_status()

    def poll(self) -> int:
        n = 0
        recv = self.bus.recv
        while True:
            msg = recv(0.0)
            if msg is None:
                return n
            n += 1
            self.handle(msg)

    def handle(self, msg: can.Message) -> None:
        aid = msg.arbitration_id
        try:
            if aid == self._id_pwm:
                data = msg.data
                if not self._rx_pwm(data):
                    return
                f = self._pwm.decode(data)
                if self.k >= 0 and seq_ahead(f[0], self.k) < 0:
                    self.pwm_late += 1      # its period has begun without it
                    return
                self._next = f
                self.pwm_seen = True
            elif aid == self._id_ref:
                if self._rx_ref(msg.data):
                    self._at_seq(self._ref.decode(msg.data))
            elif aid == self._id_param:
                if self._rx_param(msg.data):
                    f = self._param.decode(msg.data)
                    if f[1] == NODE_ID:
                        self._at_seq(f)
        except FrameDecodeError:
            self.bad_frames += 1

    def _at_seq(self, frame: tuple) -> None:
        """A reference or parameter frame: now if its sample is the next one (or past), else later."""
        if seq_ahead(frame[0], self.k + 1) <= 0:
            self._apply(frame)
        else:
            self.pending.add(frame[0], frame)

    def _apply(self, frame: tuple) -> None:
        if len(frame) == 6:     # HIL_Ref: seq, mode, speed, flux, load, crc
            self.bench.set_active_load(frame[4])
        else:                   # HIL_Param: seq, node, id, value, crc
            if not self.bench.set_param(frame[2], frame[3]):
                self.params_refused += 1

    def send_status(self, state: int | None = None) -> None:
        """A heartbeat now (e.g. the final one with DONE, or SAFE with the fault code)."""
        if state is not None:
            self.state = state
        k = max(self.k, 0)
        s = self._sts_msg
        s.timestamp = self.t0 + k * self.T_s
        s.data = bytearray(self._enc_sts(k & 0xFFFF, k & 0xFFFFFFFF, self.state, self.fault))
        self.bus.send(s)
