"""Stop-and-wait over a transport: a request is sent again every `resend_s` until its
reply (same sequence number) arrives or `timeout_s` passes (LinkError); a request seen
twice (its reply was lost) is answered again from the cache, not handled twice."""
from __future__ import annotations

import time
from collections import deque

from . import frame as fr
from .transport import LinkError, LinkURL, Transport

REQUESTS = {fr.HELLO, fr.START, fr.BEAT, fr.BYE, fr.FAIL}


class Endpoint:
    """One side of the link (`peer` names the other side in error messages)."""

    def __init__(self, transport: Transport, url: LinkURL, peer: str):
        self.transport, self.url, self.peer = transport, url, peer
        self.reader = fr.FrameReader()
        self.seq = 0  # of this side's requests
        self.inbox: deque[fr.Frame] = deque()  # the peer's new requests, not yet taken
        self.handled: int | None = None  # seq of the peer's last request taken
        self.cached: bytes | None = None  # the reply sent to it
        self.counts = {"requests": 0, "resent": 0, "duplicates": 0, "stale": 0}

    @property
    def stats(self) -> dict:
        return self.counts | {"bad_frames": self.reader.bad}

    def _pump(self, timeout: float) -> list[fr.Frame]:
        """Frames that arrived within `timeout`; duplicated requests answered here, new
        ones queued, a FAIL from the peer raised."""
        replies = []
        for f in self.reader.feed(self.transport.recv(timeout)):
            if f.type == fr.FAIL:
                raise LinkError(f"the {self.peer} failed: {_text(f.payload)}")
            if f.type not in REQUESTS:
                replies.append(f)
            elif f.seq == self.handled or any(q.seq == f.seq for q in self.inbox):
                self.counts["duplicates"] += 1
                if f.seq == self.handled and self.cached is not None:
                    self.transport.send(self.cached)
            elif self.handled is None or f.seq > self.handled:
                self.inbox.append(f)
            else:
                self.counts["stale"] += 1
        return replies

    def request(self, kind: int, payload: bytes, reply: int, timeout_s: float | None = None) -> fr.Frame:
        """Send a request and return its reply frame."""
        self.seq += 1
        self.counts["requests"] += 1
        data = fr.encode(kind, self.seq, payload)
        limit = self.url.timeout_s if timeout_s is None else timeout_s
        start = time.monotonic()
        deadline, resend = start + limit, start + self.url.resend_s
        self.transport.send(data)
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise LinkError(f"link {self.url.text}: no answer from the {self.peer} to "
                                f"{fr.NAMES[kind]} #{self.seq} within {limit:g} s")
            if now >= resend:
                self.transport.send(data)
                self.counts["resent"] += 1
                resend = now + self.url.resend_s
            for f in self._pump(min(resend, deadline) - now):
                if f.type == reply and f.seq == self.seq:
                    return f
                self.counts["stale"] += 1  # the reply to an earlier, resent request

    def next_request(self, kinds: set[int], timeout_s: float | None = None) -> fr.Frame:
        """The peer's next new request (one of `kinds`); LinkError after `timeout_s`
        (default the URL's) without one."""
        limit = self.url.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + limit
        while not self.inbox:
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkError(f"link {self.url.text}: nothing from the {self.peer} for {limit:g} s")
            for f in self._pump(min(left, 0.5)):
                self.counts["stale"] += 1  # a reply nobody waits for any more
        f = self.inbox.popleft()
        self.handled, self.cached = f.seq, None
        if f.type not in kinds:
            raise LinkError(f"link {self.url.text}: the {self.peer} sent {fr.NAMES[f.type]}, "
                            f"expected {' or '.join(fr.NAMES[k] for k in sorted(kinds))}")
        return f

    def reply(self, request: fr.Frame, kind: int, payload: bytes = b"") -> None:
        self.cached = fr.encode(kind, request.seq, payload)
        self.transport.send(self.cached)

    def fail(self, message: str) -> None:
        """Tell the peer this side failed (best effort: three copies, no answer awaited)."""
        self.seq += 1
        data = fr.encode(fr.FAIL, self.seq, message.encode()[: fr.MAX_PAYLOAD])
        for _ in range(3):
            self.transport.send(data)

    def close(self) -> None:
        self.transport.close()


def _text(payload: bytes) -> str:
    return payload.decode(errors="replace").splitlines()[0] if payload else "(no message)"
