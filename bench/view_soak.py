"""Soak and backpressure of `tbuffer view` (issue 29, item 4), on loopback, bounded in
clients and time.

`tbuffer view SCENE --no-browser --port 0` runs in a subprocess (the real CLI). Then, for
--seconds, all at once:
- --clients WebSocket clients orbit the camera about `look_at`, each sending its next
  request at --rate per second once the frame of the last one came (as a page does while
  dragging), and resting now and then (SETTLE_SECONDS and more) to get the lossless PNG;
- one of them reads slowly: it requests at the same rate (frames of 4x the side) but takes
  one message every --slow-read seconds, so the server's send to it waits (TCP
  backpressure);
- a stream of /frame requests, one in four malformed (each must be 200 or 400, never 500);
- hostile WebSocket messages on fresh sockets: oversized (close 1009), not UTF-8 (1007),
  binary and junk JSON ({"error"} replies), each followed by a good request on the socket.

Required (each is checked and reported; exit status 1 if one fails):
- no crash: the server answers to the end and exits 0 on Ctrl-C;
- its RSS grows by under 100 MB from the end of the warm-up to the end of the run;
- the slow client's frames are dropped, not queued: the server sends it fewer than half as
  many frames as it asked for (counting those still buffered when it stops asking, which
  it then drains), and the last is that of its latest request;
- every other client keeps at least half the solo frame rate: one orbiting client's,
  measured alone first for --solo seconds (the orbiting clients differ only in their
  orbit's phase, so one solo rate stands for each; the slow reader is not compared);
- every PNG served over the WebSocket has the pixels of /frame for its params.

    python bench/view_soak.py                       # 8 clients, 60 s (the issue's run)
    python bench/view_soak.py --clients 8 --seconds 12
"""
from __future__ import annotations

import argparse
import asyncio
import io
import json
import math
import random
import signal
import socket
import sys
import time
import urllib.parse
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tbuffer.tools.view import unpack_frame  # noqa: E402  (the repo's tbuffer, above)

RSS_LIMIT_MB = 100
WARMUP_SECONDS = 0.5       # a warm-up client's run; it lasts until its first frame comes




def pixels(png: bytes):
    import numpy as np
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


class Orbit:
    """Camera positions on a circle about look_at (around y), as the page's drag makes."""

    def __init__(self, summary: dict, phase: float, size: tuple[int, int]):
        cam = summary["camera"]
        self.look_at = cam["look_at"]
        d = [p - q for p, q in zip(cam["position"], self.look_at)]
        self.radius = max(math.hypot(d[0], d[2]), 1.0)
        self.height = d[1]
        self.angle = phase
        self.size = size

    def params(self) -> dict:
        self.angle += 0.05
        x, y, z = self.look_at
        pos = (x + self.radius * math.sin(self.angle), y + self.height,
               z + self.radius * math.cos(self.angle))
        return {"position": ",".join(f"{v:.6f}" for v in pos),
                "width": str(self.size[0]), "height": str(self.size[1])}


async def orbit_client(session, ws_url, orbit: Orbit, rate: float, until: float,
                       pngs: list, rest_every: float = 2.0) -> dict:
    """Request, wait for its JPEG, pace to `rate`; rest 0.5 s every rest_every seconds and
    keep the PNG. Returns {"frames": JPEG frames of its own requests, "seconds": ...}."""
    frames, seq, t0 = 0, 0, time.monotonic()
    next_rest = t0 + rest_every
    async with session.ws_connect(ws_url, max_msg_size=0) as ws:
        while time.monotonic() < until:
            seq += 1
            sent = time.monotonic()
            params = orbit.params()
            await ws.send_str(json.dumps({"seq": seq, "params": params}))
            resting = sent >= next_rest
            while True:
                msg = await ws.receive(timeout=60)
                if msg.type != 1 and msg.type != 2:     # TEXT, BINARY
                    raise RuntimeError(f"orbit client: socket ended ({msg.type}, {msg.data})")
                if msg.type == 1:
                    raise RuntimeError(f"orbit client: error {msg.data}")
                head, images = unpack_frame(msg.data)
                if head["seq"] != seq:
                    continue
                if not head["lossless"]:
                    frames += 1
                    if not resting:
                        break
                else:
                    pngs.append((params, images["tbuffer"]))
                    next_rest = time.monotonic() + rest_every
                    break
            await asyncio.sleep(max(0.0, sent + 1.0 / rate - time.monotonic()))
    return {"frames": frames, "seconds": time.monotonic() - t0}


async def slow_client(ws_url, orbit: Orbit, rate: float, until: float,
                      read_every: float, encoding: str | None = None) -> dict:
    """Requests at `rate`, reads one message every read_every seconds; at `until` it stops
    asking and drains: how many messages were waiting, and whether the last is its latest.
    encoding: the requests' "encoding" (the server's default, jpeg, if None)."""
    import aiohttp

    def small_window(addr_info):          # set before connecting: the window it advertises
        family, type_, proto, _, _ = addr_info
        sock = socket.socket(family, type_, proto)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16384)
        return sock
    seqs, sent = [], 0
    try:
        connector = aiohttp.TCPConnector(socket_factory=small_window)
    except TypeError:                     # aiohttp < 3.12: the default window
        connector = aiohttp.TCPConnector()
    async with aiohttp.ClientSession(connector=connector) as own, \
            own.ws_connect(ws_url, max_msg_size=0) as ws:

        async def send():
            nonlocal sent
            while time.monotonic() < until:
                sent += 1
                request = {"seq": sent, "params": orbit.params()}
                await ws.send_str(json.dumps(request | ({"encoding": encoding} if encoding else {})))
                await asyncio.sleep(1.0 / rate)
        transport = ws._response.connection.transport     # (aiohttp has no public handle)
        sender = asyncio.create_task(send())
        while time.monotonic() < until:    # reads from the socket only now and then
            transport.pause_reading()
            await asyncio.sleep(read_every)
            transport.resume_reading()
            try:
                msg = await ws.receive(timeout=read_every)
            except asyncio.TimeoutError:
                continue
            if msg.type == 2:
                seqs.append(unpack_frame(msg.data)[0]["seq"])
        await sender
        backlog, last = 0, None
        while True:                       # the settled PNG of the latest request ends it
            msg = await ws.receive(timeout=60)
            if msg.type != 2:
                raise RuntimeError(f"slow client: socket ended ({msg.type}, {msg.data})")
            backlog += 1
            head = unpack_frame(msg.data)[0]
            last = head["seq"]
            if head["lossless"] and last == sent:
                break
    return {"sent": sent, "received": len(seqs), "backlog": backlog, "last": last}


BAD_QUERIES = ["time=1e308", "width=0", "beta=1,0,0", "renderer=x", "fov=nan", "zz=1",
               "position=1e31,0,0", "width=%F0%9F%9A%80", "time=1&time=2", "height=99999"]


async def frame_stream(session, url, until: float, rate: float, size) -> dict:
    """GET /frame at `rate`, one in four malformed; counts by status."""
    counts: dict = {}
    rng = random.Random(1)
    while time.monotonic() < until:
        t = time.monotonic()
        if rng.random() < 0.25:
            q = rng.choice(BAD_QUERIES)
        else:
            q = urllib.parse.urlencode({"time": f"{rng.uniform(-5, 5):.3f}",
                                        "width": size[0], "height": size[1]})
        async with session.get(url + "frame?" + q) as r:
            await r.read()
            counts[r.status] = counts.get(r.status, 0) + 1
        await asyncio.sleep(max(0.0, t + 1.0 / rate - time.monotonic()))
    return counts


async def hostile(session, ws_url, until: float, size) -> dict:
    """Fresh sockets, each with one hostile message (and, where the socket survives, a
    good request after it); counts what was survived."""
    import aiohttp
    survived = {"oversized": 0, "not_utf8": 0, "binary": 0, "junk": 0}
    good = json.dumps({"seq": 1, "params": {"width": str(size[0]), "height": str(size[1])}})
    kinds = list(survived)
    i = 0
    while time.monotonic() < until:
        kind = kinds[i % len(kinds)]
        i += 1
        async with session.ws_connect(ws_url, max_msg_size=0) as ws:
            if kind == "oversized":
                await ws.send_str('{"params": {"time": "' + "1" * 100_000 + '"}}')
            elif kind == "not_utf8":
                await ws._writer.send_frame(b'{"params": "\xff"}', aiohttp.WSMsgType.TEXT)
            elif kind == "binary":
                await ws.send_bytes(b"\x00\xff" * 100)
            else:
                await ws.send_str(json.dumps({"params": [1, {"x": None}], "seq": {"a": []}}))
            msg = await ws.receive(timeout=60)
            if kind in ("oversized", "not_utf8"):
                want = 1009 if kind == "oversized" else 1007
                ok = msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED) and \
                    ws.close_code == want
            else:
                ok = msg.type == aiohttp.WSMsgType.TEXT and "error" in json.loads(msg.data)
                await ws.send_str(good)
                while ok:
                    m = await ws.receive(timeout=60)
                    if m.type != aiohttp.WSMsgType.BINARY:
                        ok = False
                    elif unpack_frame(m.data)[0]["lossless"]:
                        break
            if not ok:
                raise RuntimeError(f"hostile {kind}: got {msg.type} {str(msg.data)[:200]}, "
                                   f"close code {ws.close_code}")
            survived[kind] += 1
        await asyncio.sleep(0.2)
    return survived


async def sample_rss(pid: int, until: float, samples: list):
    import psutil
    p = psutil.Process(pid)
    while time.monotonic() < until:
        samples.append(p.memory_info().rss)
        await asyncio.sleep(0.25)


async def run_soak(url: str, pid: int, clients: int, seconds: float, solo: float,
                   rate: float, slow_read: float, size) -> dict:
    import aiohttp
    ws_url = url.replace("http", "ws") + "ws"
    async with aiohttp.ClientSession() as session:
        async with session.get(url + "scene") as r:
            summary = await r.json()
        normal = clients - 1
        orbits = [Orbit(summary, 2 * math.pi * i / clients, size) for i in range(clients)]
        # the slow reader asks for 4x the side: the TCP buffers hold fewer of its frames
        orbits[-1].size = (4 * size[0], 4 * size[1])
        # warm-up (at least the server's first frame, which builds and compiles: before the
        # RSS baseline and the solo window), then one orbiting client alone: the solo rate
        await orbit_client(session, ws_url, orbits[0], rate,
                           time.monotonic() + WARMUP_SECONDS, [])
        r = await orbit_client(session, ws_url, orbits[0], rate, time.monotonic() + solo, [],
                               rest_every=1e9)
        solo_fps = r["frames"] / r["seconds"]
        rss: list = []
        pngs: list = []
        until = time.monotonic() + seconds
        tasks = [orbit_client(session, ws_url, orbits[i], rate, until, pngs)
                 for i in range(normal)]
        tasks += [slow_client(ws_url, orbits[-1], rate, until, slow_read),
                  frame_stream(session, url, until, 10.0, size),
                  hostile(session, ws_url, until, size), sample_rss(pid, until, rss)]
        *loaded, slow, statuses, faults, _ = await asyncio.gather(*tasks)
        # every PNG served equals /frame's for its params (a sample of at most 40)
        mismatches = 0
        checked = pngs[:: max(1, len(pngs) // 40)]
        for params, png in checked:
            async with session.get(url + "frame?" + urllib.parse.urlencode(params)) as r:
                body = await r.read()
            if r.status != 200 or (pixels(body) != pixels(png)).any():
                mismatches += 1
    loaded_fps = [r["frames"] / r["seconds"] for r in loaded]
    return {"clients": clients, "seconds": seconds, "solo_fps": solo_fps,
            "loaded_fps": loaded_fps, "slow": slow, "frame_statuses": statuses,
            "hostile_survived": faults, "rss_mb": [v / 2**20 for v in rss],
            "pngs_checked": len(checked), "png_mismatches": mismatches}


def verdicts(report: dict) -> dict[str, bool]:
    rss = report["rss_mb"]
    slow = report["slow"]
    return {
        f"RSS grows < {RSS_LIMIT_MB} MB": max(rss) - rss[0] < RSS_LIMIT_MB,
        # every frame the server sent it came in, during the run or in the final drain: a
        # server that queued would have sent one (or two) per request
        "slow client: frames dropped, not queued": (
            slow["received"] + slow["backlog"] < slow["sent"] / 2
            and slow["last"] == slow["sent"]),
        "other clients keep >= half the solo rate": all(
            lo >= 0.5 * report["solo_fps"] for lo in report["loaded_fps"]),
        "/frame: only 200 and 400": set(report["frame_statuses"]) <= {200, 400}
        and 400 in report["frame_statuses"] and 200 in report["frame_statuses"],
        "hostile messages survived": all(v > 0 for v in report["hostile_survived"].values()),
        "every PNG served equals /frame's": report["pngs_checked"] > 0
        and report["png_mismatches"] == 0,
    }


def soak(scene: str = "teapot", clients: int = 8, seconds: float = 60.0, solo: float = 2.0,
         rate: float = 10.0, slow_read: float = 0.5, size=(128, 96)) -> dict:
    """Run the soak against a fresh `tbuffer view` subprocess; the report with "verdicts"
    and "exit_code" (the server's, after Ctrl-C)."""
    from tbuffer.tools.view import launch
    proc, url, lines, reader = launch(scene, "--port", "0", timeout=600)
    try:
        if url is None:
            raise RuntimeError("tbuffer view did not start: " + "".join(lines))
        report = asyncio.run(run_soak(url, proc.pid, clients, seconds, solo, rate,
                                      slow_read, size))
        report["server_alive"] = proc.poll() is None
        proc.send_signal(signal.SIGINT)
        report["exit_code"] = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(10)
    report["server_log"] = [ln.rstrip() for ln in lines]
    report["verdicts"] = verdicts(report) | {
        "no crash": report["server_alive"] and report["exit_code"] == 0 and not any(
            "Traceback" in ln or "ERROR" in ln or "Warning" in ln for ln in lines)}
    return report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="teapot")
    p.add_argument("--clients", type=int, default=8)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--solo", type=float, default=2.0,
                   help="seconds of the solo run (one orbiting client alone)")
    p.add_argument("--rate", type=float, default=10.0, help="requests per second per client")
    p.add_argument("--slow-read", type=float, default=0.5,
                   help="the slow client reads one message per this many seconds")
    p.add_argument("--size", default="128x96")
    args = p.parse_args(argv)
    if args.clients < 2 or args.seconds <= 0:
        p.error("--clients must be at least 2 and --seconds positive")
    w, _, h = args.size.partition("x")
    r = soak(args.scene, args.clients, args.seconds, args.solo, args.rate, args.slow_read,
             (int(w), int(h)))
    rss = r["rss_mb"]
    print(f"view soak: {r['clients']} clients ({r['clients'] - 1} orbiting, 1 slow reader), "
          f"{r['seconds']:g} s, {args.scene} at {args.size}")
    print(f"  solo fps:   {r['solo_fps']:.1f} (one orbiting client alone)")
    print("  loaded fps: " + " ".join(f"{v:.1f}" for v in r["loaded_fps"]))
    print(f"  slow client: {r['slow']}")
    print(f"  /frame statuses: {r['frame_statuses']}; hostile messages survived: "
          f"{r['hostile_survived']}")
    print(f"  server RSS: {rss[0]:.0f} MB at the start, {max(rss):.0f} MB at most, "
          f"{rss[-1]:.0f} MB at the end")
    print(f"  PNGs checked against /frame: {r['pngs_checked']}, mismatches {r['png_mismatches']}")
    for name, ok in r["verdicts"].items():
        print(f"  {'ok  ' if ok else 'FAIL'} {name}")
    return 0 if all(r["verdicts"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
