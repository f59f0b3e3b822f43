"""The target node: the board's fixed-step task wrapped with bus I/O and a task timer.

The task is triggered by the bench's measurement frame of sample k (``BENCH_Adc``, or ``BENCH_Meas``) (as the board's
PWM-synchronous interrupt), runs :class:`~firmware_model.app.TargetApplication` and answers
with ``TGT_Pwm`` (and ``TGT_Telemetry`` every ``telemetry_every`` samples). It measures its
own turnaround time (frame received to duties sent, ``time.perf_counter_ns``) and counts an
overrun when it exceeds the sample period. Frames are stamped in the bench's time: the
measurement frame's timestamp (its end of frame where the bus has wire time) plus the board's
task time ``task_time`` (default half a period, the rig without wire time).

The measurement comes in the layout's frame: ``BENCH_Adc`` (its 8-bit Seq names the sample
modulo 256; the encoder counter's low 16 bits are extended to the full count, so at most 32767
counts may pass between two frames) with the last ``BENCH_Aux`` (torque sensor, DC link) held,
or the rig-2025 layout's ``BENCH_Meas``.

Every frame received goes through the end-to-end checks of :mod:`dbc.e2e` (length, CRC,
sequence counter); one that fails is discarded and counted. In lockstep the rig calls
:meth:`TargetNode.tick` once per sample, the board's own sample timer: a measurement that
has not come by then counts as missing, and ``meas_timeout`` consecutive missing samples
(or no ``HIL_Status`` from the manager for ``manager_timeout`` samples, once it has been
seen) latch the safe state: PWM off, a ``TGT_Pwm`` frame with the PWM disabled and the
heartbeat with the fault code at once.
"""

from __future__ import annotations

import time

import can

from dbc.codec import FrameDecodeError, RigCodec
from dbc.e2e import Protector, RxMonitor
from dbc.node import BusNode, template
from dbc.protocol import BenchState, HilRef, ParamNode, TargetFault
from firmware_model.app import FAULT, SAFE, TargetApplication
from firmware_model.task_timing import TimingHistogram
from firmware_model.xcp.on_can import XcpOnCan

_BENCH_ENDED = (BenchState.SAFE, BenchState.FAULT, BenchState.DONE)


class TargetNode(BusNode):
    def __init__(self, bus: can.BusABC, codec: RigCodec, app: TargetApplication, *,
                 telemetry_every: int = 1, status_every: int | None = None,
                 report_timing: bool = True, meas_timeout: int = 10,
                 manager_timeout: int | None = None, meas: str = "BENCH_Meas",
                 task_time: float | None = None) -> None:
        super().__init__(bus, codec, app.T_s, node_id=ParamNode.TARGET, status="TGT_Status",
                         hot=meas, seq_bits=codec[meas].signal_bits(0))
        self.app = app
        app.clock = time.perf_counter_ns     # per-estimator step times inside the task
        self.telemetry_every = max(1, int(telemetry_every))
        if status_every:
            self.status_every = status_every
        self.report_timing = report_timing
        self._meas = codec[meas]
        self.compact = meas == "BENCH_Adc"
        self.seq_mask = (1 << codec[meas].signal_bits(0)) - 1
        self.task_time = 0.5 * app.T_s if task_time is None else task_time
        aux = codec["BENCH_Aux"]
        self._aux, self._id_aux = aux, aux.frame_id
        self.rx["BENCH_Aux"] = RxMonitor("BENCH_Aux", aux.length, Protector(aux.frame_id, aux.length), timed=True)
        self._rx_aux = self.rx["BENCH_Aux"].check
        self.torque_count = self.vdc_count = 0      # the last BENCH_Aux (held)
        self.enc_count = 0                          # the extended encoder counter
        pwm, tel = codec["TGT_Pwm"], codec["TGT_Telemetry"]
        self._enc_pwm, self._enc_tel = pwm.encode, tel.encode
        self._id_meas = self._meas.frame_id
        self._bench_sts = codec["BENCH_Status"]
        self._id_bench_sts = self._bench_sts.frame_id
        self._id_hil_sts = codec["HIL_Status"].frame_id
        #: The frame IDs :meth:`handle` acts on (for the bus's acceptance filter).
        self.rx_ids: tuple[int, ...] = (self._id_meas, self._id_ref, self._id_param, self._id_hil_sts,
                                        self._id_bench_sts) + ((self._id_aux,) if self.compact else ())
        #: the XCP slave (firmware_model.xcp, :meth:`attach_xcp`), None without [xcp]
        self.xcp: XcpOnCan | None = None
        self._id_xcp = -1
        self._protect_pwm = Protector(pwm.frame_id, pwm.length).protect
        self._rx_meas = self.rx[meas].check
        self.meas_timeout = meas_timeout
        self.manager_timeout = manager_timeout or max(1, round(0.1 / app.T_s))
        self.meas_missing = 0           # consecutive samples without a measurement
        self.meas_missing_total = 0
        self.k_manager = -1             # sample at which HIL_Status was last seen
        self.safe_at: int | None = None
        self.bench_state = BenchState.INIT
        self._pwm_msg = template(pwm)
        self._send_tel = self.evaluation_sender(tel)
        self.done = False           # the bench reported the end of the run (or a fault)
        self.overruns = 0
        self.turnaround_us = 0.0
        self.turnarounds = TimingHistogram()   # the turnarounds (us), for metrics, in bounded memory
        self.seq_errors = 0
        self.samples = 0

    def attach_xcp(self, xcp: XcpOnCan) -> None:
        """Serve XCP: its commands are handled as they come, its DTOs sent after each task."""
        self.xcp = xcp
        self._id_xcp = xcp.cmd_id
        self.rx_ids += (xcp.cmd_id,)

    def send_status(self, k: int | None = None) -> None:
        """A heartbeat now (at start-up, before any measurement, and at the end)."""
        k = max(self.k if k is None else k, 0)
        self.heartbeat(k * self.T_s, k, self.app.state, self.app.fault)

    def stats(self) -> dict:
        app = self.app
        return {"seq_errors": self.seq_errors, "bad_frames": self.bad_frames,
                "params_refused": self.params_refused, "state": app.state,
                "fault": app.fault, "samples": self.samples, "meas_missing": self.meas_missing_total,
                "trips": [{"sample": k, "t": k * self.T_s, "fault": f} for k, f in app.trips],
                "estimator_divergences": {e.name: n for e, n in zip(app.estimators, app.divergences,
                                                                       strict=True)},
                "plugins": {e.name: e.report() for e in app.estimators if hasattr(e, "report")},
                "rx": self.rx_stats(), **({"xcp": self.xcp.stats()} if self.xcp is not None else {})}

    def tick(self, k: int) -> None:
        """The board's sample timer of sample k (lockstep): count a missing measurement, watch
        the manager's heartbeat, and go safe on a timeout."""
        if self.k >= k:
            self.meas_missing = 0
        else:
            self.meas_missing += 1
            self.meas_missing_total += 1
            if self.meas_missing >= self.meas_timeout:
                self.go_safe(TargetFault.MEAS_TIMEOUT, k)
        if self.k_manager >= 0 and k - self.k_manager > self.manager_timeout:
            self.go_safe(TargetFault.MANAGER_LOST, k)

    def go_safe(self, fault: int, k: int | None = None) -> None:
        """PWM off (a TGT_Pwm frame with the PWM disabled) and the heartbeat with the fault code,
        at sample ``k`` (default: the last measurement's)."""
        app = self.app
        if app.state in (SAFE, FAULT):
            return
        k = max(self.k, 0) if k is None else k
        app.k = k
        app.safe_state(fault)
        self.safe_at = k
        ts = k * self.T_s + self.task_time
        m = self._pwm_msg
        m.timestamp = ts
        m.data = self._protect_pwm(bytearray(self._enc_pwm(k & 0xFFFF, 0.5, 0.5, 0.5, 0, 0.0, 0)))
        self.bus.send(m)
        self.send_status(k)

    def handle(self, msg: can.Message) -> None:
        if msg.arbitration_id == self._id_meas:
            if self.xcp is not None and self.xcp.hold and self.xcp.holding():
                self.xcp.held.append(msg)       # the task waits for the master to start DAQ
                return
            if self._rx_meas(msg.data):
                try:
                    self._on_meas(msg)
                except FrameDecodeError:
                    self.bad_frames += 1
        else:
            BusNode.handle(self, msg)

    def release_held(self) -> None:
        """The measurements kept while the task waited for the XCP master, once the hold is over."""
        x = self.xcp
        if x is not None and x.held and not x.holding():
            held, x.held = x.held, []
            for m in held:
                self.handle(m)

    def on_other(self, msg: can.Message) -> None:
        aid = msg.arbitration_id
        if aid == self._id_xcp:
            self.xcp.on_command(msg)       # type: ignore[union-attr]
            if self.xcp.held:              # type: ignore[union-attr]
                self.release_held()
        elif aid == self._id_aux:
            if self._rx_aux(msg.data):
                f = self._aux.decode(msg.data)
                self.torque_count, self.vdc_count = f.Aux_TorqueAdc, f.Aux_VdcAdc
        elif aid == self._id_hil_sts:
            self.k_manager = max(self.k, 0)
        elif aid == self._id_bench_sts:
            f = self._bench_sts.decode(msg.data)
            state = f.BenchSts_State
            d = f.BenchSts_Sample - self.k
            if self.seq_mask == 0xFF and self.k >= 0 and abs(d) >= 128:
                # the 8-bit Adc_Seq lost track (a gap of 128 frames or more): the heartbeat's k decides
                self.k += round(d / 256) * 256
                self.seq_errors += 1
            if state in _BENCH_ENDED:
                self.done = True
                self.bench_state = BenchState(state)

    def on_ref(self, f: HilRef) -> None:
        self.app.set_reference(f.Ref_Mode, f.Ref_Speed, f.Ref_Flux, f.Ref_Load)

    def on_param(self, name: str, value: float) -> bool:
        return self.app.set_param(name, value)

    def _on_meas(self, msg: can.Message) -> None:
        t0 = time.perf_counter_ns()
        if self.compact:
            seq, ia, ib, enc_lo, _crc = self._meas.decode(msg.data)
            d = (enc_lo - self.enc_count) & 0xFFFF
            self.enc_count = enc = self.enc_count + (d - 0x10000 if d >= 0x8000 else d)
            torque, vdc = self.torque_count, self.vdc_count
        else:
            seq, ia, ib, enc, torque, vdc, _bench_state, _crc = self._meas.decode(msg.data)
        mask = self.seq_mask
        k = self.k + 1 if self.k >= 0 else seq
        if (k & mask) != seq:
            self.seq_errors += 1
            k = (self.k & ~mask) | seq
            if k <= self.k:
                k += mask + 1
        self.k = k
        self.app.k = k - 1          # the application counts its samples from here
        if self.pending.items:
            self.apply_due(k)
        app = self.app
        app.step(ia, ib, enc, torque, vdc)
        ts = msg.timestamp + self.task_time
        m = self._pwm_msg
        m.timestamp = ts
        m.data = self._protect_pwm(bytearray(self._enc_pwm(k & 0xFFFF, app.d_a, app.d_b, app.d_c, app.enable,
                                                           app.brake_cmd, 0)))
        self.bus.send(m)
        t1 = time.perf_counter_ns()
        ta = (t1 - t0) * 1e-3
        self.turnaround_us = ta
        self.turnarounds.add(ta)
        if ta * 1e-6 > self.T_s:
            self.overruns += 1
        self.samples += 1
        if k % self.telemetry_every == 0:
            w_meas, w1, psi1, w2, psi2, idr, iqr, i_d, i_q = app.telemetry()
            self._send_tel(ts, self._enc_tel(k & 0xFFFF, app.state, app.fault,
                                             ta if self.report_timing else 0.0,
                                             self.overruns if self.report_timing else 0,
                                             w_meas, w1, psi1, w2, psi2, idr, iqr, i_d, i_q))
        if k % self.status_every == 0:
            self.heartbeat(ts, k, app.state, app.fault)
        if self.xcp is not None:
            self.xcp.after_task(k, ts)
