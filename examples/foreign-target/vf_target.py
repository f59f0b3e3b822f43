"""A foreign target for ``hil bench``: an open-loop V/f drive written only with python-can and cantools.

    python vf_target.py --bus socketcan:vcan0 --dbc dbc/rig.dbc --fs 4000 [--f 10] [--ramp 0.5]

It does what docs/protocol.md asks of any target, and nothing of this project is imported:

- announces itself with ``TGT_Status`` (state OFF) every 10 ms until measurements come;
- on each measurement frame (``BENCH_Adc`` of the compact layouts, or ``BENCH_Meas``) checks its
  length and CRC, extends the sequence counter to the sample index k, and answers at once with
  ``TGT_Pwm`` (Pwm_Seq = k mod 65536, three duties, enable, brake command, CRC);
- the duties: sinusoidal PWM of a voltage vector of frequency f (ramped from 0 to ``--f`` Hz in
  ``--ramp`` s) and amplitude ``--boost + --v-per-hz * f`` V on the DC link ``--u-dc``;
- PWM enabled once the schedule's ``HIL_Ref`` says RUN; the brake command forwards its load;
- a heartbeat every 10 ms of samples (``TgtSts_Sample`` = k, state RUN);
- exits when ``BENCH_Status`` says DONE, SAFE or FAULT, or after ``--timeout`` s of silence once
  the bench has been heard (before its first frame it waits up to ``--wait`` s: a bench may take
  long to start, a bench that has gone quiet is gone).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import can
import cantools

RUN_STATE, OFF_STATE = 2, 0         # TgtSts_State
REF_RUN = 2                         # Ref_Mode RUN (see the DBC's value table)


def crc8(data: bytes, init: int = 0xFF) -> int:
    """CRC-8 SAE J1850: polynomial 0x1D, initial 0xFF, final XOR 0xFF."""
    c = init
    for b in data:
        c ^= b
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
    return c ^ 0xFF


def e2e_ok(frame_id: int, data: bytes) -> bool:
    """The last byte is the CRC over the frame ID (2 bytes, little-endian) and the other bytes."""
    return crc8(frame_id.to_bytes(2, "little") + bytes(data[:-1])) == data[-1]


def protect(frame_id: int, data: bytearray) -> bytearray:
    data[-1] = crc8(frame_id.to_bytes(2, "little") + bytes(data[:-1]))
    return data


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bus", required=True, help="INTERFACE:CHANNEL, as python-can names them")
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--fs", type=float, required=True, help="the board's sample rate (Hz)")
    ap.add_argument("--f", type=float, default=10.0, help="final stator frequency (Hz)")
    ap.add_argument("--ramp", type=float, default=0.5, help="s from 0 to --f")
    ap.add_argument("--v-per-hz", type=float, default=3.8, help="V (phase peak) per Hz")
    ap.add_argument("--boost", type=float, default=5.0, help="V at 0 Hz")
    ap.add_argument("--u-dc", type=float, default=325.0, help="DC link (V)")
    ap.add_argument("--timeout", type=float, default=30.0, help="s of silence from the bench before giving up")
    ap.add_argument("--wait", type=float, default=300.0, help="s to wait for the bench's first frame")
    a = ap.parse_args()
    interface, channel = a.bus.split(":", 1)
    db = cantools.database.load_file(a.dbc)
    m_adc, m_meas, m_pwm = db.get_message_by_name("BENCH_Adc"), db.get_message_by_name("BENCH_Meas"), \
        db.get_message_by_name("TGT_Pwm")
    m_sts, m_bsts, m_ref = (db.get_message_by_name(n) for n in ("TGT_Status", "BENCH_Status", "HIL_Ref"))
    bus = can.Bus(interface=interface, channel=channel, fd=True)
    T_s = 1.0 / a.fs
    k, theta, enable, load = -1, 0.0, 0, 0.0
    bad = sent = 0
    status_every = max(1, round(0.01 / T_s))
    last_hb = last_rx = time.monotonic()
    heard = False
    bench_ids = {m_adc.frame_id, m_meas.frame_id, m_bsts.frame_id}

    def heartbeat(state: int) -> None:
        d = m_sts.encode({"TgtSts_Seq": max(k, 0) & 0xFFFF, "TgtSts_Sample": max(k, 0), "TgtSts_State": state,
                          "TgtSts_Fault": 0})
        bus.send(can.Message(arbitration_id=m_sts.frame_id, data=d, is_fd=True, bitrate_switch=True,
                             is_extended_id=False))

    try:
        while True:
            msg = bus.recv(0.01)
            now = time.monotonic()
            if k < 0 and now - last_hb > 0.01:
                heartbeat(OFF_STATE)
                last_hb = now
            if msg is None:
                if now - last_rx > (a.timeout if heard else a.wait):
                    print("vf_target: the bench is silent; giving up" if heard else
                          f"vf_target: no frame from a bench in {a.wait:g} s; giving up", file=sys.stderr)
                    return 3
                continue
            last_rx = now
            fid = msg.arbitration_id
            heard = heard or fid in bench_ids       # the bench itself, not other traffic on the bus
            if fid in (m_adc.frame_id, m_meas.frame_id):
                if len(msg.data) != (m_adc if fid == m_adc.frame_id else m_meas).length or not e2e_ok(fid, msg.data):
                    bad += 1
                    continue
                # the sequence counter (8 bits in BENCH_Adc, 16 in BENCH_Meas): k advances by its difference
                seq, mask = (msg.data[0], 0xFF) if fid == m_adc.frame_id else (msg.data[0] | msg.data[1] << 8, 0xFFFF)
                step = (seq - k) & mask if k >= 0 else 1
                if step == 0:
                    bad += 1            # a repeat: discarded
                    continue
                k = seq if k < 0 else k + step
                t = k * T_s
                f = a.f * min(1.0, t / a.ramp) if a.ramp > 0 else a.f
                v = a.boost + a.v_per_hz * f
                m = min(0.5, v / a.u_dc)
                duties = [0.5 + m * math.cos(theta - i * 2.0 * math.pi / 3.0) for i in range(3)]
                theta = (theta + 2.0 * math.pi * f * T_s) % (2.0 * math.pi)
                d = bytearray(m_pwm.encode({"Pwm_Seq": k & 0xFFFF, "Pwm_DutyA": duties[0], "Pwm_DutyB": duties[1],
                                            "Pwm_DutyC": duties[2], "Pwm_Enable": enable,
                                            "Pwm_BrakeCmd": min(max(load, 0.0), 65.0), "Pwm_Crc": 0}))
                bus.send(can.Message(arbitration_id=m_pwm.frame_id, data=protect(m_pwm.frame_id, d), is_fd=True,
                                     bitrate_switch=True, is_extended_id=False))
                sent += 1
                if k % status_every == 0:
                    heartbeat(RUN_STATE)
            elif fid == m_ref.frame_id and e2e_ok(fid, msg.data):
                r = m_ref.decode(msg.data, decode_choices=False)
                enable = 1 if r["Ref_Mode"] == REF_RUN else 0
                load = float(r["Ref_Load"])
            elif fid == m_bsts.frame_id:
                if m_bsts.decode(msg.data, decode_choices=False)["BenchSts_State"] in (3, 4, 5):
                    break
    finally:
        bus.shutdown()
    print(f"vf_target: {sent} duty frames for samples up to k = {k}; {bad} bad measurement frames")
    return 0


if __name__ == "__main__":
    sys.exit(main())
