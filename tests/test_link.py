"""Learning over a link (docs/link.md): the frames, the URLs, the stop-and-wait exchange,
and the two sides in two processes over UDP on localhost and over a pseudo-terminal pair."""
from __future__ import annotations

import json
import os
import re
import select
import socket
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import yaml

from icpwb.errors import ConfigError
from icpwb.cosim.config.scenario import SCENARIO_DIR
from icpwb.cosim.link import frame as fr
from icpwb.cosim.link.endpoint import Endpoint
from icpwb.cosim.link.transport import (Faults, FaultyTransport, LinkError, UDPTransport,
                                        parse_url)
from icpwb.cosim.results.recorder import open_run
from icpwb.learning.io import IterationRow, read_table

ICPWB = Path(sys.executable).with_name("icpwb")


# ------------------------------------------------------------------------------ frames
def test_a_frame_is_laid_out_as_documented():
    data = fr.encode(fr.HELLO, 7, b"ab")
    # magic, version 1, type 1, seq 7, length 2, payload, by hand
    head = bytes([0xA5, 0x5A, 1, 1, 0, 0, 0, 7, 0, 2]) + b"ab"
    assert data[:-4] == head
    assert struct.unpack(">I", data[-4:])[0] == zlib.crc32(head[2:])
    assert zlib.crc32(b"123456789") == 0xCBF43926  # the CRC-32 standard's check value


def test_every_single_bit_flip_is_caught_by_the_checksum():
    good, after = fr.encode(fr.BEAT, 3, b"payload!"), fr.encode(fr.BEAT, 4, b"next")
    pad = bytes(fr.MAX_PAYLOAD + 16)  # room for any length a flip may claim
    for i in range(len(good)):
        for bit in range(8):
            spoilt = bytearray(good)
            spoilt[i] ^= 1 << bit
            reader = fr.FrameReader()
            got = reader.feed(bytes(spoilt) + after + pad)
            assert [(f.seq, f.payload) for f in got] == [(4, b"next")], (i, bit)


def test_a_truncated_frame_waits_for_its_rest_and_garbage_is_skipped():
    a, b = fr.encode(fr.START, 1, b'{"x":1}'), fr.encode(fr.ACK, 1)
    reader = fr.FrameReader()
    assert reader.feed(b"\x00\xa5junk" + a[:9]) == []
    got = reader.feed(a[9:] + b"\xa5\x5a\x09" + b)  # a false magic between the frames
    assert [(f.type, f.seq, f.payload) for f in got] == [(fr.START, 1, b'{"x":1}'), (fr.ACK, 1, b"")]
    assert reader.bad == 1


def test_a_corrupted_frame_is_dropped_and_the_next_one_read():
    bad = bytearray(fr.encode(fr.CMD, 5, b"\x01\x02\x03"))
    bad[12] ^= 0x10
    reader = fr.FrameReader()
    got = reader.feed(bytes(bad) + fr.encode(fr.CMD, 6, b"\x04"))
    assert [(f.seq, f.payload) for f in got] == [(6, b"\x04")] and reader.bad == 1


def test_beat_and_cmd_payloads_round_trip_and_refuse_a_wrong_length():
    beat = fr.Beat(4, 1.25, 1.9166, 0.004, 15.1, 2.03, 2, True, (14.0, 15.5, 16.25))
    assert fr.unpack_beat(fr.pack_beat(beat)) == beat
    with pytest.raises(ValueError, match="says 3 samples"):
        fr.unpack_beat(fr.pack_beat(beat)[:-8])
    assert fr.unpack_cmd(fr.pack_cmd(9, (0.63, 0.08, 1.1), True)) == (9, (0.63, 0.08, 1.1), True)
    with pytest.raises(ValueError, match="shorter than its head"):
        fr.unpack_cmd(b"\x00")


# -------------------------------------------------------------------------------- URLs
def test_urls_parse():
    u = parse_url("udp://127.0.0.1:47000?timeout=3&resend=0.1")
    assert (u.scheme, u.host, u.port, u.timeout_s, u.resend_s) == ("udp", "127.0.0.1", 47000, 3.0, 0.1)
    s = parse_url("serial:///dev/ttyUSB0?baud=57600")
    assert (s.scheme, s.host, s.baud, s.timeout_s) == ("serial", "/dev/ttyUSB0", 57600, 10.0)


@pytest.mark.parametrize("url, says", [
    ("tcp://host:1", "scheme must be udp:// or serial://"),
    ("udp://127.0.0.1", "expected udp://HOST:PORT"),
    ("udp://127.0.0.1:99999", "port must be a number"),
    ("udp://h:5/x", "has no path"),
    ("udp://h:5?baud=9600", "unknown option baud"),
    ("serial://dev/ttyS0", "three slashes"),
    ("serial:///dev/ttyS0?baud=1234", "baud 1234 is not one of"),
    ("serial:///dev/ttyS0?timeout=x", "timeout must be a number"),
    ("udp://h:5?timeout=1&resend=2", "must be shorter than timeout"),
])
def test_bad_urls_are_refused_in_one_line(url, says):
    with pytest.raises(ConfigError, match=re.escape(says)) as err:
        parse_url(url)
    assert "\n" not in str(err.value) and url in str(err.value)


# ---------------------------------------------------------------- stop-and-wait exchange
def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_requests_over_a_lossy_link_are_each_handled_once_in_order():
    url = parse_url(f"udp://127.0.0.1:{_free_port()}?timeout=5&resend=0.02")
    server = Endpoint(FaultyTransport(UDPTransport(url, listen=True),
                                      Faults(drop=0.3, corrupt=0.2), seed=3), url, "client")
    client = Endpoint(UDPTransport(url, listen=False), url, "server")
    handled = []

    def serve():
        while len(handled) < 40:
            req = server.next_request({fr.BEAT})
            handled.append(req.payload)
            server.reply(req, fr.CMD, req.payload[::-1])
        try:  # keep answering resent requests until the client is done
            server.next_request({fr.BEAT}, timeout_s=1.0)
        except LinkError:
            pass

    thread = threading.Thread(target=serve)
    thread.start()
    try:
        answers = [client.request(fr.BEAT, f"m{i:02d}".encode(), fr.CMD).payload for i in range(40)]
    finally:
        thread.join(timeout=20)
        client.close()
        server.close()
    assert handled == [f"m{i:02d}".encode() for i in range(40)]  # no loss, no repeat
    assert answers == [f"m{i:02d}".encode()[::-1] for i in range(40)]
    assert client.stats["resent"] > 0 and server.stats["duplicates"] > 0
    assert server.stats["bad_frames"] > 0  # the corrupted ones, caught by their CRC


def test_a_peer_that_never_answers_is_a_one_line_link_error():
    url = parse_url(f"udp://127.0.0.1:{_free_port()}?timeout=0.5&resend=0.1")
    client = Endpoint(UDPTransport(url, listen=False), url, "target")
    t0 = time.monotonic()
    with pytest.raises(LinkError, match=r"no answer from the target to HELLO #1 within 0.5 s"):
        client.request(fr.HELLO, b"{}", fr.INFO)
    assert 0.45 < time.monotonic() - t0 < 3.0
    assert client.stats["resent"] >= 3
    client.close()


# ------------------------------------------------------------------- two processes
SHORT_LEARNING = {"iterations": 3, "random_points": 2, "periods": 2, "baseline_periods": 2,
                  "final_periods": 2, "max_settle_periods": 4}


def _scenarios(tmp_path: Path, link: str) -> tuple[Path, Path, Path]:
    """(target, host, local) scenarios of a short learning run: the shipped link pair and,
    for reference, the same learning with controller and plant in one process."""
    def load(name):
        return yaml.safe_load((SCENARIO_DIR / name).read_text())

    model = str(SCENARIO_DIR / "motor_model_op.json")
    target = load("bench_target_90bpm.yaml")
    target["duration"] = 120.0
    target["controller"]["options"]["model"] = model
    host = load("modulation_90bpm_link.yaml")
    host["link"] = link
    host["duration"] = 120.0
    host["learning"].update(SHORT_LEARNING)
    local = load("modulation_90bpm.yaml")
    local["duration"] = 120.0
    local["controller"]["options"]["model"] = model
    local["learning"].update(SHORT_LEARNING)
    paths = []
    for name, sc in (("target", target), ("host", host), ("local", local)):
        sc["output"] = {"dir": str(tmp_path / "runs")}
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(sc, sort_keys=False))
        paths.append(path)
    return tuple(paths)


def _serve(scenario: Path, listen: str, *faults: str) -> subprocess.Popen:
    """`icpwb bench serve`, returned once it listens."""
    proc = subprocess.Popen([str(ICPWB), "bench", "serve", str(scenario), "--listen", listen,
                             "--pacing", "none", "--wait", "120", *faults],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    for line in proc.stderr:
        if "waiting on" in line:  # then drained, so that its messages never block it
            proc.lines = []
            threading.Thread(target=lambda: proc.lines.extend(proc.stderr), daemon=True).start()
            return proc
    proc.wait()
    raise AssertionError(f"bench serve ended before listening (rc {proc.returncode})")


def _run(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([str(ICPWB), *map(str, args)], capture_output=True, text=True, timeout=timeout)


def _iterations(run_dir: Path) -> np.ndarray:
    with open_run(run_dir / "run.h5") as f:
        it = read_table(f, IterationRow)
    return np.column_stack([it.iteration, it.delay_s, it.magnitude_mm, it.J, it.p2p_mmHg])


@pytest.fixture(scope="module")
def local_reference(fmu_dir, tmp_path_factory):
    """The short learning run in one process: what the split run must reproduce."""
    tmp = tmp_path_factory.mktemp("local")
    _, _, local = _scenarios(tmp, "udp://127.0.0.1:1")
    done = _run("-q", "--json", "run", local)
    assert done.returncode == 0, done.stderr
    return _iterations(tmp / "runs" / "modulation_90bpm"), json.loads(done.stdout)


def _split_run(tmp_path: Path, listen: str, link: str, *faults: str):
    target, host, _ = _scenarios(tmp_path, link)
    server = _serve(target, listen, *faults)
    try:
        done = _run("-q", "--json", "run", host)
        server.wait(timeout=120)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    return done, server, tmp_path / "runs"


@pytest.mark.parametrize("faults", [(), ("--drop", "0.1", "--corrupt", "0.1", "--delay", "2")],
                         ids=["clean", "drop-corrupt-delay"])
def test_udp_split_run_learns_exactly_as_the_local_run(local_reference, tmp_path, faults):
    port = _free_port()
    url = f"udp://127.0.0.1:{port}?resend=0.05"
    done, server, runs = _split_run(tmp_path, f"udp://127.0.0.1:{port}", url, *faults)
    assert done.returncode == 0, done.stderr
    assert server.returncode == 0, "".join(server.lines)
    summary = json.loads(done.stdout)
    ref_it, ref = local_reference
    got = _iterations(runs / "modulation_90bpm_link")
    assert got.shape == (3, 5)
    # lockstep: the same beats, thetas and costs as in one process, whatever the link lost
    np.testing.assert_allclose(got, ref_it, rtol=1e-9, atol=1e-12)
    assert summary["icp"]["amplification"] == pytest.approx(ref["icp"]["amplification"], rel=1e-9)
    assert summary["learning"]["iterations"] == 3 and summary["learning"]["complete"] is True
    if faults:
        link = summary["link"]
        assert link["resent"] + link["duplicates"] > 0  # losses happened and were repaired
    target = json.loads((runs / "bench_target_90bpm" / "summary.json").read_text())
    assert target["status"] == "complete" and target["stop_reason"] == "controller_finished"


def _pty_pair():
    """Two pseudo-terminals whose master ends this thread joins: a null-modem cable."""
    m1, s1 = os.openpty()
    m2, s2 = os.openpty()
    stop = threading.Event()

    def relay():
        while not stop.is_set():
            ready, _, _ = select.select([m1, m2], [], [], 0.1)
            for src in ready:
                try:
                    data = os.read(src, 65536)
                except OSError:
                    continue
                os.write(m2 if src == m1 else m1, data)

    thread = threading.Thread(target=relay, daemon=True)
    thread.start()

    def close():
        stop.set()
        thread.join(timeout=2)
        for fd in (m1, s1, m2, s2):
            os.close(fd)

    return os.ttyname(s1), os.ttyname(s2), close


def test_serial_split_run_over_a_pty_pair_with_drops(local_reference, tmp_path):
    a, b, close = _pty_pair()
    try:
        done, server, runs = _split_run(tmp_path, f"serial://{a}?baud=115200",
                                        f"serial://{b}?baud=115200&resend=0.05", "--drop", "0.1")
    finally:
        close()
    assert done.returncode == 0, done.stderr
    assert server.returncode == 0, "".join(server.lines)
    np.testing.assert_allclose(_iterations(runs / "modulation_90bpm_link"), local_reference[0],
                               rtol=1e-9, atol=1e-12)


def test_a_link_that_stops_answering_fails_cleanly_and_keeps_the_finished_iterations(fmu_dir, tmp_path):
    port = _free_port()
    target, host, _ = _scenarios(tmp_path, f"udp://127.0.0.1:{port}?timeout=2&resend=0.1")
    sc = yaml.safe_load(host.read_text())
    sc["learning"].update(iterations=8)
    host.write_text(yaml.safe_dump(sc))
    server = _serve(target, f"udp://127.0.0.1:{port}")
    proc = subprocess.Popen([str(ICPWB), "run", str(host)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    printed, lines = 0, []
    try:
        for line in proc.stderr:
            lines.append(line)
            printed += bool(re.match(r"iteration +\d+/8:", line))
            if printed == 2:
                server.kill()  # the target dies: nothing answers any more
                break
        out, err = proc.communicate(timeout=60)
    finally:
        for p in (server, proc):
            if p.poll() is None:
                p.kill()
            p.wait()
    assert printed == 2
    assert proc.returncode == 1
    errors = [l for l in err.splitlines() if l.startswith("icpwb: error:")]
    assert len(errors) == 1 and "nothing from the target for 2 s" in errors[0], err
    summary = json.loads((tmp_path / "runs" / "modulation_90bpm_link" / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["learning"]["iterations"] >= 2
    it = _iterations(tmp_path / "runs" / "modulation_90bpm_link")
    assert it.shape[0] == summary["learning"]["iterations"] and np.all(np.isfinite(it))


def test_run_refuses_a_bad_link_url_in_one_line(tmp_path):
    _, host, _ = _scenarios(tmp_path, "udp://127.0.0.1:1")
    done = _run("run", host, "--link", "udp://127.0.0.1")
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith("icpwb: error: link URL 'udp://127.0.0.1'")


def test_serve_refuses_a_learning_scenario_and_checks_the_pacing():
    from icpwb.cosim.config.scenario import load_scenario
    from icpwb.cosim.link.target import check_pacing, serve

    with pytest.raises(ConfigError, match="the learning section belongs to the host's scenario"):
        serve(load_scenario(SCENARIO_DIR / "modulation_90bpm.yaml"), "udp://127.0.0.1:1")
    target = load_scenario(SCENARIO_DIR / "bench_target_90bpm.yaml")
    assert check_pacing(target, None) is target
    assert check_pacing(target, "none").scenario.plant.pacing == "none"
    assert check_pacing(target, "realtime").scenario.plant.pacing == "realtime"
    with pytest.raises(ConfigError, match="--pacing must be one of"):
        check_pacing(target, "fast")


def test_a_target_whose_run_ends_first_fails_the_host_with_its_message(fmu_dir, tmp_path):
    port = _free_port()
    target, host, _ = _scenarios(tmp_path, f"udp://127.0.0.1:{port}")
    sc = yaml.safe_load(target.read_text())
    sc["duration"] = 5.0  # about 7 beats: learning cannot finish
    target.write_text(yaml.safe_dump(sc))
    server = _serve(target, f"udp://127.0.0.1:{port}")
    try:
        done = _run("run", host)
        server.wait(timeout=60)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    assert done.returncode == 1 and server.returncode == 1
    errors = [l for l in done.stderr.splitlines() if l.startswith("icpwb: error:")]
    assert len(errors) == 1 and "the target failed: the target's run ended at duration" in errors[0], \
        done.stderr
    summary = json.loads((tmp_path / "runs" / "modulation_90bpm_link" / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["learning"]["complete"] is False
