"""``hil vcan up|down|status [IFACE]``: a SocketCAN virtual interface with CAN FD.

``up`` loads the ``vcan`` module, creates the interface with the CAN FD MTU (72) and sets it
up; it is idempotent (an interface already up is left alone, an existing one is brought to
the FD MTU and up). ``down`` deletes it. Commands run through ``sudo -n`` when not root. The
interface name is checked strictly before it reaches a command line, and an existing
interface that is not a CAN one (``lo``, ``eth0``) is never changed or deleted.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

from hil.errors import HilError

NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,14}$")   # Linux IFNAMSIZ 16 incl. the NUL
CANFD_MTU = 72
ARPHRD_CAN = "280"                                     # /sys/class/net/IFACE/type of a CAN interface


def check_name(iface: str) -> str:
    if not isinstance(iface, str) or not NAME.match(iface):
        raise HilError(f"interface name {iface!r}: expected a letter then up to 14 letters, digits, '_' or '-'")
    return iface


def _sys(iface: str) -> Path:
    return Path("/sys/class/net") / iface


def status(iface: str = "vcan0") -> dict:
    check_name(iface)
    d = _sys(iface)
    if not d.exists():
        return {"iface": iface, "exists": False, "socketcan": Path("/proc/net/can").exists()}
    read = lambda n: (d / n).read_text().strip() if (d / n).exists() else ""  # noqa: E731
    flags = int(read("flags") or "0", 16)
    return {"iface": iface, "exists": True, "up": bool(flags & 1), "mtu": int(read("mtu") or 0),
            "fd": int(read("mtu") or 0) >= CANFD_MTU, "type": read("type"),
            "can": read("type") == ARPHRD_CAN, "socketcan": True}


def _must_be_can(st: dict, action: str) -> None:
    if st["exists"] and not st["can"]:
        raise HilError(f"{st['iface']}: exists and is not a CAN interface (type {st['type'] or '?'}); "
                       f"not {action} it")


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    if os.geteuid() != 0:
        if shutil.which("sudo") is None:
            raise HilError(f"{' '.join(cmd)}: needs root, and sudo is not installed")
        cmd = ["sudo", "-n", *cmd]
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    except FileNotFoundError:
        raise HilError(f"{cmd[0]} not found: install iproute2 (ip) and kmod (modprobe)") from None


def _must(cmd: list[str], what: str) -> None:
    r = _run(cmd)
    if r.returncode != 0:
        msg = (r.stderr or r.stdout).strip()
        if "password" in msg or "sudo" in msg:
            raise HilError(f"{what}: needs root (sudo without a password did not work): {msg}")
        if "Operation not permitted" in msg:
            raise HilError(f"{what}: not permitted (run as root, or give CAP_NET_ADMIN): {msg}")
        raise HilError(f"{what}: {msg or 'failed'}")


def up(iface: str = "vcan0") -> dict:
    check_name(iface)
    st = status(iface)
    _must_be_can(st, "changing")
    if st["exists"] and st["up"] and st["fd"]:
        return st
    if not st["exists"]:
        if not st["socketcan"] and not Path("/sys/module/vcan").exists() and shutil.which("modprobe") is None:
            raise HilError("this kernel has no SocketCAN (no /proc/net/can) and there is no modprobe to load it: "
                           "use --bus hil_uds:NAME instead, or ../shared/vcanvm/run-in-vcan-vm.sh")
        if not Path("/sys/module/vcan").exists():
            r = _run(["modprobe", "vcan"])
            if r.returncode != 0 and not Path("/sys/module/vcan").exists():
                raise HilError("this kernel has no SocketCAN vcan module (modprobe vcan failed: "
                               f"{(r.stderr or r.stdout).strip()}); use --bus hil_uds:NAME instead, "
                               "or ../shared/vcanvm/run-in-vcan-vm.sh")
        _must(["ip", "link", "add", "dev", iface, "type", "vcan"], f"creating {iface}")
    _must(["ip", "link", "set", iface, "mtu", str(CANFD_MTU)], f"setting the CAN FD MTU of {iface}")
    _must(["ip", "link", "set", "up", iface], f"setting {iface} up")
    return status(iface)


def down(iface: str = "vcan0") -> dict:
    check_name(iface)
    st = status(iface)
    _must_be_can(st, "deleting")
    if st["exists"]:
        _must(["ip", "link", "delete", iface], f"deleting {iface}")
    return status(iface)
