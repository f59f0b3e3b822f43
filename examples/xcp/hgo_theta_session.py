"""An XCP session with pyxcp against the rig's virtual target: what ControlDesk or CANape would do.

    hil a2l EXPERIMENT -o target.a2l
    python examples/xcp/hgo_theta_session.py --a2l target.a2l -c examples/xcp/pyxcp_conf.py [--theta 5000]

1. connects (retrying while the rig starts), checks the target's EPK against the A2L's;
2. reads ``hgo.theta`` at its A2L address;
3. runs a DAQ list on the target's ``1ms`` event for ``--seconds`` of the target's time
   (``task.k``, ``hgo.w_m_hat``, ``meas.w_m``, with the slave's timestamps) and counts what it got:
   every ODT, the sample counter's steps, the timestamps' steps;
4. downloads ``--theta`` into ``hgo.theta`` (if given) and reads it back;
5. prints a JSON summary on stdout and exits 0, or 1 if DAQ lost an ODT or the EPK differs (the
   summary is the one line that starts with ``{``: pyxcp's logs may come after it).

The A2L is read with pya2ldb; pyxcp's own options (``-c CONFIG``, ``-l LEVEL``) follow ours.
"""

from __future__ import annotations

import argparse
import itertools
import json
import struct
import sys
import time


def a2l_addresses(path: str) -> tuple[dict[str, int], str, int]:
    """Measurement and characteristic addresses by name, the EPK and its address."""
    import pya2l
    from pya2l import model
    s = pya2l.import_a2l(path, in_memory=True, progress_bar=False, loglevel="ERROR")
    addr = {m.name: m.ecu_address.address for m in s.query(model.Measurement).all()}
    addr.update({c.name: c.address for c in s.query(model.Characteristic).all()})
    mp = s.query(model.ModPar).first()
    return addr, mp.epk.identifier, mp.addr_epk[0].address


def say(summary: dict) -> None:
    """The session's summary: one line of JSON on stdout, in one write (pyxcp's listener thread may
    still be logging there, through rich, as the session closes)."""
    sys.stdout.write(json.dumps(summary) + "\n")
    sys.stdout.flush()


def connect(x, timeout: float) -> bool:
    """CONNECT, retried while the rig starts. XCP on CAN has no counter in its CTOs: a CONNECT the
    target read late (queued on its socket while it started, or on a loaded machine) is answered
    after the master gave up on it, and that answer would be taken for the next command's. So a
    CONNECT answered after a failed one is not trusted: the session lets the late answers come,
    drops them until none has come for a second and connects again (CONNECT may be repeated).
    Done when a CONNECT is answered, sent once, with no failure since the last such quiet second
    (one ``x.connect()`` that sent more than one CONNECT counts as a failure); False after
    ``timeout`` s. Each CONNECT waits at most 2 s (pyxcp's transport timeout, in ns, is restored
    after: a longer one, ``HIL_XCP_TIMEOUT``, is for the session's commands)."""
    end = time.monotonic() + timeout
    t_command = x.transport.timeout
    x.transport.timeout = min(t_command, 2_000_000_000)
    try:
        return _connect(x, end)
    finally:
        x.transport.timeout = t_command


def _connect(x, end: float) -> bool:
    failed = False
    while True:
        sent = x.transport.frames_sent
        try:
            x.connect()
        except Exception as exc:      # the rig may still be starting, or the machine is loaded
            if time.monotonic() > end:
                say({"error": f"no XCP slave answered: {exc}"})
                return False
            failed = True
            time.sleep(0.2)
            continue
        # pyxcp repeats a CONNECT that timed out (unless connect_retries = 0): then this answer
        # may be the late one of an earlier CONNECT, and the repeat's is still to come
        failed = failed or x.transport.frames_sent - sent > 1
        if not failed:
            return True
        quiet, give_up = time.monotonic(), time.monotonic() + 10.0
        while time.monotonic() - quiet < 1.0 and time.monotonic() < give_up:
            time.sleep(0.1)
            with x.transport.resQueue_condition:
                if x.transport.resQueue:
                    x.transport.resQueue.clear()
                    quiet = time.monotonic()
        if time.monotonic() > end:
            say({"error": "no CONNECT was answered cleanly (one try, no late answer before it) in time"})
            return False
        failed = False


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--a2l", required=True)
    p.add_argument("--theta", type=float)
    p.add_argument("--seconds", type=float, default=1.0)
    p.add_argument("--connect-timeout", type=float, default=60.0)
    ours, rest = p.parse_known_args()
    sys.argv = [sys.argv[0], *rest]          # pyxcp reads -c CONFIG from here

    from pyxcp.cmdline import ArgumentParser
    from pyxcp.daq_stim import DaqList, DaqOnlinePolicy

    addr, epk, epk_address = a2l_addresses(ours.a2l)
    rows: list[tuple[int, int, list]] = []

    class Collect(DaqOnlinePolicy):
        def on_daq_list(self, daq_list: int, ts0: int, ts1: int, payload: list) -> None:
            rows.append((daq_list, ts1, list(payload)))

    names = ("task.k", "hgo.w_m_hat", "meas.w_m")
    daq = DaqList(name="hgo", event_num=0, stim=False, enable_timestamps=True, priority=0, prescaler=1,
                  measurements=[(n, addr[n], 0, "U32" if n == "task.k" else "F32") for n in names])
    policy = Collect([daq])
    out: dict = {}
    with ArgumentParser(description="hil XCP session").run(policy=policy) as x:
        if not connect(x, ours.connect_timeout):
            return 1
        got_epk = x.shortUpload(len(epk), epk_address)[:len(epk)].decode("ascii", "replace")
        out["epk"] = {"a2l": epk, "target": got_epk}
        out["theta"] = struct.unpack("<f", x.shortUpload(4, addr["hgo.theta"])[:4])[0]
        events = x.getDaqInfo()["channels"]
        daq.event_num = next(j for j, e in enumerate(events) if e["name"] == "1ms")
        policy.setup()
        policy.start()
        t_end = ours.seconds * 1e9          # the slave's timestamps, in ns
        give_up = time.monotonic() + 30.0 + 20.0 * ours.seconds
        while not rows or rows[-1][1] - rows[0][1] < t_end - 1e6:
            if time.monotonic() > give_up:      # the run ended (or stalled) before the DAQ's time was up
                say({"error": f"DAQ: {len(rows)} samples, then nothing for too long"})
                return 1
            time.sleep(0.005)
        policy.stop()
        ks = [r[2][0] for r in rows]
        steps = sorted({b - a for a, b in itertools.pairwise(ks)})
        out["daq"] = {"samples": len(rows), "k_first": ks[0], "k_last": ks[-1], "k_steps": steps,
                      "ts_steps_ns": sorted({b[1] - a[1] for a, b in itertools.pairwise(rows)}),
                      "w_m_hat_last": rows[-1][2][1]}
        if ours.theta is not None:
            x.setMta(addr["hgo.theta"])
            x.download(struct.pack("<f", ours.theta))
            out["theta_written"] = struct.unpack("<f", x.shortUpload(4, addr["hgo.theta"])[:4])[0]
        x.disconnect()
    say(out)
    ok = out["epk"]["a2l"] == out["epk"]["target"] and len(out["daq"]["k_steps"]) == 1
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
