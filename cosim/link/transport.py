"""Byte carriers behind one interface: UDP datagrams and a serial port (pyserial), and
a fault layer that drops, delays or corrupts what passes through it (bench serve's
--drop/--delay/--corrupt).

URLs: ``udp://HOST:PORT`` and ``serial:///dev/ttyX?baud=115200``; either may add
``timeout=S`` (silence after which the link counts as dead, default 10 s) and
``resend=S`` (wait for a reply before sending a request again, default 0.2 s).
"""
from __future__ import annotations

import random
import select
import socket
import time
from dataclasses import dataclass
from urllib.parse import parse_qsl, urlsplit

from icpwb.errors import ConfigError, WorkbenchError

BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)


class LinkError(WorkbenchError):
    """The link failed: it stopped answering, or the far side reported a failure."""


@dataclass(frozen=True)
class LinkURL:
    scheme: str  # udp | serial
    host: str  # udp: host name or address; serial: the device path
    port: int  # udp only (0 for serial)
    baud: int  # serial only
    timeout_s: float
    resend_s: float
    text: str


def parse_url(text: str) -> LinkURL:
    """A link URL, or a one-line ConfigError naming what is wrong with it."""
    where = f"link URL '{text}'"
    parts = urlsplit(str(text))
    try:
        query = dict(parse_qsl(parts.query, strict_parsing=bool(parts.query)))
    except ValueError:
        raise ConfigError(f"{where}: malformed query '{parts.query}'") from None
    allowed = {"udp": {"timeout", "resend"}, "serial": {"timeout", "resend", "baud"}}
    if parts.scheme not in allowed:
        raise ConfigError(f"{where}: scheme must be udp:// or serial://, got "
                          f"'{parts.scheme or '(none)'}'")
    unknown = sorted(set(query) - allowed[parts.scheme])
    if unknown:
        raise ConfigError(f"{where}: unknown option {unknown[0]} (known: "
                          f"{', '.join(sorted(allowed[parts.scheme]))})")

    def seconds(key: str, default: float) -> float:
        try:
            value = float(query.get(key, default))
        except ValueError:
            raise ConfigError(f"{where}: {key} must be a number of seconds, got "
                              f"'{query[key]}'") from None
        if not 0.0 < value <= 3600.0:
            raise ConfigError(f"{where}: {key} must be in (0, 3600] s, got {value}")
        return value

    timeout, resend = seconds("timeout", 10.0), seconds("resend", 0.2)
    if resend >= timeout:
        raise ConfigError(f"{where}: resend {resend} s must be shorter than timeout {timeout} s")
    if parts.scheme == "udp":
        if parts.path not in ("", "/"):
            raise ConfigError(f"{where}: a UDP URL has no path (udp://HOST:PORT)")
        try:
            port = parts.port
        except ValueError:
            raise ConfigError(f"{where}: port must be a number in 1..65535") from None
        if not parts.hostname or port is None or port == 0:
            raise ConfigError(f"{where}: expected udp://HOST:PORT with a port in 1..65535")
        return LinkURL("udp", parts.hostname, port, 0, timeout, resend, text)
    if parts.netloc or not parts.path.startswith("/"):
        raise ConfigError(f"{where}: expected serial:///dev/DEVICE (three slashes, an absolute path)")
    try:
        baud = int(query.get("baud", 115200))
    except ValueError:
        raise ConfigError(f"{where}: baud must be a whole number, got '{query['baud']}'") from None
    if baud not in BAUDS:
        raise ConfigError(f"{where}: baud {baud} is not one of {', '.join(map(str, BAUDS))}")
    return LinkURL("serial", parts.path, 0, baud, timeout, resend, text)


class Transport:
    """Moves bytes: `send` a frame, `recv` whatever arrived within `timeout` seconds
    (b'' for nothing). Frames are cut by icpwb.cosim.link.frame.FrameReader."""

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def recv(self, timeout: float) -> bytes:
        raise NotImplementedError

    def close(self) -> None:
        pass


class UDPTransport(Transport):
    """One datagram per frame. The listening side answers whoever wrote to it last."""

    def __init__(self, url: LinkURL, listen: bool):
        try:
            infos = socket.getaddrinfo(url.host, url.port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise ConfigError(f"link URL '{url.text}': unknown host {url.host} ({exc.strerror})") from None
        family, _, _, _, addr = infos[0]
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.peer = None if listen else addr
        if listen:
            try:
                self.sock.bind(addr)
            except OSError as exc:
                self.sock.close()
                raise LinkError(f"link {url.text}: cannot listen: {exc.strerror or exc}") from None

    def send(self, data: bytes) -> None:
        if self.peer is None:
            return  # nobody has written yet: nobody to answer
        try:
            self.sock.sendto(data, self.peer)
        except OSError:
            pass  # a datagram lost on the way is what resend is for

    def recv(self, timeout: float) -> bytes:
        ready, _, _ = select.select([self.sock], [], [], max(timeout, 0.0))
        if not ready:
            return b""
        try:
            data, addr = self.sock.recvfrom(65536)
        except OSError:  # e.g. ICMP port unreachable reported on a later call
            return b""
        self.peer = addr
        return data

    def close(self) -> None:
        self.sock.close()


class SerialTransport(Transport):
    """A serial port through pyserial (a pseudo-terminal's slave works the same)."""

    def __init__(self, url: LinkURL):
        try:
            import serial  # pyserial: only the serial transport needs it
        except ImportError:
            raise ConfigError("serial links need pyserial (pip install pyserial)") from None
        try:
            self.port = serial.Serial(url.host, baudrate=url.baud, timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"link {url.text}: cannot open {url.host}: "
                            f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None

    def send(self, data: bytes) -> None:
        self.port.write(data)
        self.port.flush()

    def recv(self, timeout: float) -> bytes:
        ready, _, _ = select.select([self.port.fileno()], [], [], max(timeout, 0.0))
        if not ready:
            return b""
        return self.port.read(max(self.port.in_waiting, 1))

    def close(self) -> None:
        self.port.close()


def open_transport(url: LinkURL, listen: bool) -> Transport:
    return UDPTransport(url, listen) if url.scheme == "udp" else SerialTransport(url)


@dataclass(frozen=True)
class Faults:
    """What the fault layer does to each frame, in each direction: drop it with
    probability `drop`, flip one of its bytes with probability `corrupt`, send it
    `delay_ms` late."""

    drop: float = 0.0
    corrupt: float = 0.0
    delay_ms: float = 0.0

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt"):
            p = getattr(self, name)
            if not 0.0 <= p < 1.0:
                raise ConfigError(f"--{name} must be a probability in [0, 1), got {p}")
        if not 0.0 <= self.delay_ms <= 10000.0:
            raise ConfigError(f"--delay must be in [0, 10000] ms, got {self.delay_ms}")

    @property
    def any(self) -> bool:
        return bool(self.drop or self.corrupt or self.delay_ms)


class FaultyTransport(Transport):
    """`inner` with `faults` applied to what is sent and what is received."""

    def __init__(self, inner: Transport, faults: Faults, seed: int = 0):
        self.inner, self.faults, self.rng = inner, faults, random.Random(seed)
        self.counts = {"dropped": 0, "corrupted": 0}

    def _spoil(self, data: bytes) -> bytes | None:
        f = self.faults
        if data and self.rng.random() < f.drop:
            self.counts["dropped"] += 1
            return None
        if data and self.rng.random() < f.corrupt:
            self.counts["corrupted"] += 1
            spoilt = bytearray(data)
            spoilt[self.rng.randrange(len(spoilt))] ^= 1 << self.rng.randrange(8)
            return bytes(spoilt)
        return data

    def send(self, data: bytes) -> None:
        data = self._spoil(data)
        if data is None:
            return
        if self.faults.delay_ms:
            time.sleep(self.faults.delay_ms / 1000.0)
        self.inner.send(data)

    def recv(self, timeout: float) -> bytes:
        data = self.inner.recv(timeout)
        return self._spoil(data) or b""

    def close(self) -> None:
        self.inner.close()
