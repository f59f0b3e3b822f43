"""The bench node: the plant wrapped with bus I/O; the time master of the lockstep.

Sample k: ``sample(k)`` reads the sensors at t_k = k T_s and sends the measurement (and
``BENCH_Truth``, and the heartbeat every 10 ms); ``advance(k)`` integrates the plant over
[t_k, t_k+1] with the duties of sample k-1 (the one-period computation delay of the
board: the duties computed from the samples of k are applied from t_k+1). A ``TGT_Pwm``
frame that has not arrived in time leaves the last duties in force; after
``pwm_timeout`` consecutive missing samples the bench switches the inverter gates off
(the motor coasts), reports the SAFE state and sends its heartbeat with the fault code
at once.

The measurement goes out in the layout's frame (:mod:`dbc.layouts`): the 8-byte ``BENCH_Adc``
(currents, the encoder counter's low 16 bits, an 8-bit Seq) every sample with ``BENCH_Aux``
(torque sensor, DC link, state) every ``aux_every`` samples, sent first so that a bus without
wire time delivers it before the sample's measurement; or the 16-byte ``BENCH_Meas`` of the
rig-2025 layout with all of them.

The PWM update at t_k latches the newest duties that have arrived by then (the PWM unit's
shadow registers): those of k-1 when the bus and the task were fast enough (the papers'
one-period delay), else older ones that came after their update instant, which are applied a
period (or more) late and counted (``pwm_deferred``). A frame older than the duties in force is
stale: discarded and counted as late.

Every frame received goes through the end-to-end checks of :mod:`dbc.e2e` (length, CRC,
sequence counter): a frame that fails is discarded and counted.
"""

from __future__ import annotations

import can

from dbc.codec import FrameDecodeError, RigCodec
from dbc.e2e import Protector
from dbc.node import BusNode, template
from dbc.protocol import BenchFault, BenchState, HilRef, ParamNode
from dbc.seq import seq_ahead
from host.bench import Bench

INIT, RUNNING, SAFE, DONE = BenchState.INIT, BenchState.RUNNING, BenchState.SAFE, BenchState.DONE
#: Runtime parameters the bench node takes itself (the plant's are host.bench's BENCH_PARAMS).
NODE_PARAMS = ("bench.reset",)


class BenchNode(BusNode):
    def __init__(self, bus: can.BusABC, codec: RigCodec, bench: Bench, *, truth_every: int = 1,
                 status_every: int | None = None, pwm_timeout: int = 10, t0: float = 0.0,
                 meas: str = "BENCH_Meas", aux_every: int = 0, design_delay: int = 1) -> None:
        super().__init__(bus, codec, bench.cfg.T_s, node_id=ParamNode.BENCH, status="BENCH_Status",
                         hot="TGT_Pwm")
        self.bench = bench
        self.t0 = t0
        self.truth_every = max(1, int(truth_every))
        if status_every:
            self.status_every = status_every
        self.pwm_timeout = pwm_timeout
        meas, tru = codec[meas], codec["BENCH_Truth"]
        self.compact = meas.name == "BENCH_Adc"
        self.aux_every = max(0, int(aux_every)) if self.compact else 0
        self._enc_meas, self._enc_tru = meas.encode, tru.encode
        aux = codec["BENCH_Aux"]
        self._enc_aux, self._aux_msg = aux.encode, template(aux)
        self._protect_aux = Protector(aux.frame_id, aux.length).protect
        self._pwm = codec["TGT_Pwm"]
        self._id_pwm = self._pwm.frame_id
        #: The frame IDs :meth:`handle` acts on (for the bus's acceptance filter).
        self.rx_ids: tuple[int, ...] = (self._id_pwm, self._id_ref, self._id_param)
        self._meas_msg = template(meas)
        self._send_tru = self.evaluation_sender(tru)
        self._protect_meas = Protector(meas.frame_id, meas.length).protect
        self._rx_pwm = self.rx["TGT_Pwm"].check
        tim = codec["BENCH_Timing"]
        self._enc_tim, self._tim_msg = tim.encode, template(tim)
        # Real-time statistics (set by a wall-clock pacer; zero in lockstep virtual time).
        self.jitter_us = 0.0
        self.jitter_max_us = 0.0
        self.overruns = 0
        self.send_timing = False
        self.state = INIT
        self.fault = BenchFault.NONE
        # Duties: the last received TGT_Pwm record and the active one.
        self._next = self._pwm.record(-1, 0.5, 0.5, 0.5, 0, 0.0, 0)
        self._active = self._next
        self.pwm_seen = False
        self.pwm_missing = 0        # consecutive
        self.pwm_missing_total = 0
        self.pwm_late = 0           # stale: older than the duties in force
        self.pwm_deferred = 0       # applied at a later PWM update than the one after their sample
        self.design_delay = max(1, int(design_delay))   # the periods the design expects (the bus's budget)
        self.pwm_off_design = 0     # applied later than that
        self.safe_at: int | None = None     # sample of the (last) SAFE transition
        self.resets = 0             # SAFE cleared by bench.reset

    def has_duties_for(self, k: int) -> bool:
        """Whether the duties computed from the samples of ``k`` have come."""
        return self._next[0] == k & 0xFFFF

    def sample(self, k: int) -> None:
        """Sensors at t_k -> BENCH_Meas (+ BENCH_Truth, heartbeat)."""
        self.k = k
        if self.pending.items:
            self.apply_due(k)
        if self.state == INIT:
            self.state = RUNNING
        seq = k & 0xFFFF
        t = self.t0 + k * self.T_s
        b = self.bench
        if b.adc_delay:     # the sample-and-hold falls inside the period that starts now
            f = self._next        # what advance(k) latches at this PWM update
            b.set_adc_duties(f[1], f[2], f[3], 0 if self.state == SAFE else f[4])
        ia, ib, enc, torque, vdc = b.sample()
        m = self._meas_msg
        m.timestamp = t
        send = self.bus.send
        if self.compact:
            if self.aux_every and k % self.aux_every == 0:
                a = self._aux_msg
                a.timestamp = t
                a.data = self._protect_aux(bytearray(self._enc_aux(seq, torque, vdc, self.state, 0)))
                send(a)
            m.data = self._protect_meas(bytearray(self._enc_meas(k & 0xFF, ia, ib, enc & 0xFFFF, 0)))
        else:
            m.data = self._protect_meas(bytearray(self._enc_meas(seq, ia, ib, enc, torque, vdc, self.state, 0)))
        send(m)
        if k % self.truth_every == 0:
            self._send_tru(t, self._enc_tru(seq, *b.truth()))
        if k % self.status_every == 0:
            self.heartbeat(t, k, self.state, self.fault)
            if self.send_timing:
                m = self._tim_msg
                m.timestamp = t
                m.data = bytearray(self._enc_tim(seq, self.jitter_us, self.jitter_max_us, self.overruns))
                send(m)

    def advance(self, k: int) -> None:
        """Integrate the plant over [t_k, t_k+1] with the newest duties arrived by t_k (those
        computed at k-1, or older ones that came late: counted as deferred)."""
        nxt = self._next
        if nxt is not self._active:
            if nxt[0] != (k - 1) & 0xFFFF:
                self.pwm_deferred += 1
                if nxt[0] != (k - self.design_delay) & 0xFFFF:
                    self.pwm_off_design += 1
            self._active = nxt
            self.pwm_missing = 0
        elif self.pwm_seen and k > 0:
            self.pwm_missing += 1
            self.pwm_missing_total += 1
            if self.pwm_missing >= self.pwm_timeout and self.state != SAFE:
                self.go_safe(BenchFault.PWM_TIMEOUT)
        _, d_a, d_b, d_c, enable, brake, _crc = self._active
        if self.state == SAFE:
            enable = 0
        self.bench.advance(d_a, d_b, d_c, enable, brake)

    def stats(self) -> dict:
        return {"pwm_missing": self.pwm_missing_total, "pwm_late": self.pwm_late,
                "pwm_deferred": self.pwm_deferred, "pwm_off_design": self.pwm_off_design,
                "bad_frames": self.bad_frames, "params_refused": self.params_refused,
                "state": self.state, "fault": self.fault,
                "safe_at_sample": self.safe_at, "resets": self.resets, "samples": self.k + 1,
                "rx": self.rx_stats(), "plant": self.bench.stats()}

    def go_safe(self, fault: int, announce: bool = True) -> None:
        """Inverter gates off, motor coasts; latched. The heartbeat says so at once."""
        if self.state == SAFE:
            return
        self.state = SAFE
        self.fault = fault
        self.safe_at = self.k
        if announce:
            self.send_status()

    def handle(self, msg: can.Message) -> None:
        if msg.arbitration_id != self._id_pwm:
            BusNode.handle(self, msg)
            return
        data = msg.data
        if not self._rx_pwm(data):
            return
        try:
            f = self._pwm.decode(data)
        except FrameDecodeError:
            self.bad_frames += 1
            return
        if self.pwm_seen and seq_ahead(f[0], self._next[0]) <= 0:
            self.pwm_late += 1      # no newer than the duties in force or waiting: stale
            return
        self._next = f
        self.pwm_seen = True

    def on_ref(self, f: HilRef) -> None:
        self.bench.set_active_load(f.Ref_Load)

    def on_param(self, name: str, value: float) -> bool:
        if name in NODE_PARAMS:     # bench.reset
            return self.reset(value)
        return self.bench.set_param(name, value)

    def reset(self, value: float = 1.0) -> bool:
        """The bench's reset (``bench.reset`` = 1), as an operator's reset button: a SAFE bench
        (gates off after a PWM timeout, a stop) is RUNNING again with no fault, its PWM watchdog
        rearmed; the gates follow the duties' enable from the next PWM update (a target that is
        itself in SAFE keeps them off until its ``ctrl.reset``). The heartbeat says so at once.
        Refused (False) for any other value; a bench that is not SAFE is left as it is."""
        if value != 1.0:
            return False
        if self.state == SAFE:
            self.state = RUNNING
            self.fault = BenchFault.NONE
            self.pwm_missing = 0
            self.resets += 1
            self.send_status()
        return True

    def send_status(self, state: int | None = None) -> None:
        """A heartbeat now (e.g. the final one with DONE, or SAFE with the fault code)."""
        if state is not None:
            self.state = state
        k = max(self.k, 0)
        self.heartbeat(self.t0 + k * self.T_s, k, self.state, self.fault)
