"""The link's frames and messages (docs/link.md has the tables).

A frame is ``A5 5A | version u8 | type u8 | seq u32 | length u16 | payload | crc32 u32``,
big-endian, the CRC-32 (zlib's) over version..payload. The magic lets a byte stream
(serial) find the next frame after garbage; UDP carries one frame per datagram and is
decoded by the same reader.
"""
from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass

MAGIC = b"\xa5\x5a"
VERSION = 1
HEADER = struct.Struct(">2sBBIH")  # magic, version, type, seq, length
CRC = struct.Struct(">I")
MAX_PAYLOAD = 8192  # a beat of 300 samples is 2.4 kB; anything longer is garbage

# message types: requests, and the reply that answers each
HELLO, INFO, START, ACK, BEAT, CMD, BYE, FAIL = range(1, 9)
NAMES = {HELLO: "HELLO", INFO: "INFO", START: "START", ACK: "ACK", BEAT: "BEAT", CMD: "CMD",
         BYE: "BYE", FAIL: "FAIL"}

BEAT_HEAD = struct.Struct(">IdddddIBH")  # index, start, end, conv, mean, p2p, violations, settled, n
CMD_HEAD = struct.Struct(">IBH")  # beat index answered, flags, number of shape fields
CMD_DONE = 1


@dataclass(frozen=True)
class Frame:
    type: int
    seq: int
    payload: bytes


def encode(kind: int, seq: int, payload: bytes = b"") -> bytes:
    """One frame's bytes."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"link payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = HEADER.pack(MAGIC, VERSION, kind, seq & 0xFFFFFFFF, len(payload)) + payload
    return body + CRC.pack(zlib.crc32(body[2:]))


class FrameReader:
    """Bytes in, whole frames out. A frame with a bad checksum, an unknown version or
    type, or an impossible length is skipped (counted in `bad`), and the reader resyncs
    at the next magic; a truncated frame waits for the rest of its bytes."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.bad = 0

    def feed(self, data: bytes) -> list[Frame]:
        self.buf += data
        out: list[Frame] = []
        while True:
            start = self.buf.find(MAGIC)
            if start < 0:  # keep a last byte that may be the magic's first half
                del self.buf[: max(len(self.buf) - 1, 0)]
                return out
            del self.buf[:start]
            if len(self.buf) < HEADER.size:
                return out
            _, version, kind, seq, length = HEADER.unpack_from(self.buf)
            if version != VERSION or kind not in NAMES or length > MAX_PAYLOAD:
                self._skip()
                continue
            end = HEADER.size + length + CRC.size
            if len(self.buf) < end:
                return out
            (crc,) = CRC.unpack_from(self.buf, end - CRC.size)
            if crc != zlib.crc32(bytes(self.buf[2: end - CRC.size])):
                self._skip()
                continue
            out.append(Frame(kind, seq, bytes(self.buf[HEADER.size: end - CRC.size])))
            del self.buf[:end]

    def _skip(self) -> None:
        self.bad += 1
        del self.buf[:1]  # the magic was not a frame's: look for the next one


# ---------------------------------------------------------------------------- payloads
def pack_json(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=True).encode()


def unpack_json(payload: bytes) -> dict:
    obj = json.loads(payload.decode())
    if not isinstance(obj, dict):
        raise ValueError("link message: expected a JSON object")
    return obj


@dataclass(frozen=True)
class Beat:
    """One ended beat as the target measured it (the learner's cost needs the samples)."""

    index: int
    start_s: float
    end_s: float
    convergence_mm: float  # the tracking controller's adaptation measure (inf: none yet)
    mean_mmHg: float
    p2p_mmHg: float
    violations: int  # controller ticks of the beat with a limited channel out of bounds
    settled: bool  # convergence_mm below the host's epsilon
    icp: tuple[float, ...]  # the beat's ICP samples, one per controller tick [mmHg]


def pack_beat(b: Beat) -> bytes:
    head = BEAT_HEAD.pack(b.index, b.start_s, b.end_s, b.convergence_mm, b.mean_mmHg,
                          b.p2p_mmHg, b.violations, int(b.settled), len(b.icp))
    return head + struct.pack(f">{len(b.icp)}d", *b.icp)


def unpack_beat(payload: bytes) -> Beat:
    if len(payload) < BEAT_HEAD.size:
        raise ValueError(f"BEAT of {len(payload)} bytes is shorter than its head")
    index, start, end, conv, mean, p2p, viol, settled, n = BEAT_HEAD.unpack_from(payload)
    if len(payload) != BEAT_HEAD.size + 8 * n:
        raise ValueError(f"BEAT says {n} samples but carries {len(payload) - BEAT_HEAD.size} bytes")
    icp = struct.unpack_from(f">{n}d", payload, BEAT_HEAD.size)
    return Beat(index, start, end, conv, mean, p2p, viol, bool(settled), icp)


def pack_cmd(beat_index: int, shape: tuple[float, ...], done: bool) -> bytes:
    return CMD_HEAD.pack(beat_index, CMD_DONE if done else 0, len(shape)) + \
        struct.pack(f">{len(shape)}d", *shape)


def unpack_cmd(payload: bytes) -> tuple[int, tuple[float, ...], bool]:
    """(beat index answered, pulse shape for the next beat, learning done)."""
    if len(payload) < CMD_HEAD.size:
        raise ValueError(f"CMD of {len(payload)} bytes is shorter than its head")
    index, flags, n = CMD_HEAD.unpack_from(payload)
    if len(payload) != CMD_HEAD.size + 8 * n:
        raise ValueError(f"CMD says {n} shape fields but carries {len(payload) - CMD_HEAD.size} bytes")
    return index, struct.unpack_from(f">{n}d", payload, CMD_HEAD.size), bool(flags & CMD_DONE)
