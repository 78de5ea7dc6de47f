"""Serial ports: listing them, opening one at 57600 8N1, and errors that say what to do.

Opening any pyserial URL (``/dev/rfcomm0``, ``COM5``, ``socket://…``,
``loop://``), exclusively on device paths; a failure becomes a
:class:`LinkError` naming the fix: a missing port lists those that exist,
permission names the group, a busy port says how to find the holder.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections.abc import Sequence
from dataclasses import dataclass

import serial
import serial.tools.list_ports

BAUD_RATE = 57600
READ_TIMEOUT_S = 0.1
"""How long one blocking read waits; bounds how fast a link closes."""
WRITE_TIMEOUT_S = 0.2
"""A write that cannot complete this fast is a link fault, never a stalled loop."""


class LinkError(Exception):
    """A port that cannot be used; the message says what to do."""


class PortNotFoundError(LinkError):
    """The device does not exist (often a typo); lists the ports that do."""


class PortPermissionError(LinkError):
    """The user may not open the device; names the group that grants access."""


class PortBusyError(LinkError):
    """Another program holds the port."""


@dataclass(frozen=True, slots=True)
class PortInfo:
    """A serial port the OS knows of."""

    device: str
    description: str
    hwid: str


def list_ports() -> list[PortInfo]:
    """Serial ports on this machine (ttyS, ttyUSB, ttyACM, rfcomm, COM…), sorted."""
    ports = [
        PortInfo(p.device, p.description or "", p.hwid or "")
        for p in serial.tools.list_ports.comports()
    ]
    # rfcomm devices are listed by pyserial only when bound; add any that exist.
    known = {p.device for p in ports}
    with contextlib.suppress(OSError):
        for entry in sorted(os.listdir("/dev")):
            if entry.startswith("rfcomm") and f"/dev/{entry}" not in known:
                ports.append(PortInfo(f"/dev/{entry}", "Bluetooth RFCOMM", ""))
    return sorted(ports, key=lambda p: p.device)


def describe_ports(ports: Sequence[PortInfo] | None = None) -> str:
    """One line naming the ports that exist, or what to check when there are none."""
    ports = list_ports() if ports is None else ports
    if not ports:
        return (
            "no serial ports found: pair the robot and bind it"
            " (sudo rfcomm bind 0 <robot's Bluetooth address>), or plug in the USB adapter"
        )
    return "ports here: " + ", ".join(
        f"{p.device} ({p.description})" if p.description and p.description != "n/a" else p.device
        for p in ports
    )


def is_device_path(url: str) -> bool:
    """True for a plain device name (``/dev/rfcomm0``, ``COM5``), False for a URL."""
    return "://" not in url


def _group_of(path: str) -> str | None:
    try:
        import grp

        return grp.getgrgid(os.stat(path).st_gid).gr_name
    except (ImportError, KeyError, OSError):
        return None


def classify_open_error(url: str, exc: BaseException) -> LinkError:
    """Turn pyserial's open failure into an error that says what to do."""
    text = str(exc)
    code = getattr(exc, "errno", None)
    if code == errno.ENOENT or "FileNotFoundError" in text or "No such file" in text:
        return PortNotFoundError(f"no such port {url!r}; {describe_ports()}")
    if (
        code in (errno.EACCES, errno.EPERM)
        or "PermissionError" in text
        or "ermission denied" in text
    ):
        group = _group_of(url) or "dialout"
        return PortPermissionError(
            f"permission denied opening {url!r}: it belongs to the group {group!r};"
            f" add yourself with 'sudo usermod -aG {group} $USER' and log in again"
        )
    if code == errno.EBUSY or "exclusively lock" in text or "Access is denied" in text:
        return PortBusyError(
            f"{url!r} is busy: another program holds it (find it with 'fuser {url}';"
            " close minicom, screen, another emir-console, or stop ModemManager)"
        )
    return LinkError(f"cannot open {url!r}: {text}")


def open_port(url: str) -> serial.SerialBase:
    """Open ``url`` at 57600 8N1, exclusively where the OS supports it.

    Raises a :class:`LinkError` subclass that says what to do.
    """
    if is_device_path(url) and url.startswith("/") and not os.path.exists(url):
        raise PortNotFoundError(f"no such port {url!r}; {describe_ports()}")
    try:
        port = serial.serial_for_url(
            url,
            baudrate=BAUD_RATE,
            bytesize=serial.EIGHTBITS,
            parity=serial.PARITY_NONE,
            stopbits=serial.STOPBITS_ONE,
            timeout=READ_TIMEOUT_S,
            write_timeout=WRITE_TIMEOUT_S,
            do_not_open=True,
        )
        if is_device_path(url) and os.name == "posix":
            port.exclusive = True
        port.open()
    except (serial.SerialException, OSError, ValueError) as exc:
        raise classify_open_error(url, exc) from exc
    return port
