"""Benchmark `tsdob serve` with N headless Chromium clients (not a test: it prints figures).

    .venv/bin/python scripts/bench_server.py [--seconds 60] [--clients 3] [--twin] [--screenshot out.png]

Starts the app in-process on a free port, opens N Playwright pages on Debian's Chromium,
waits for the arm to appear, then measures for `--seconds`:
- the sim's real-time factor (sim seconds advanced / wall seconds) and tick overruns,
- the page update rate: websocket frames received per second by each page, and how often
  the `sim time` of the status line changes per second in the page (sampled at 10 Hz).
"""

from __future__ import annotations

import argparse
import re
import socket
import tempfile
import time
from dataclasses import replace

from playwright.sync_api import sync_playwright

from app.runtime.loop import Runner
from app.scenario import Scenario
from app.server.app import serve

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SIM_TIME = re.compile(r"sim time\s+([0-9.]+)\s*s")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--clients", type=int, default=3)
    ap.add_argument("--twin", action="store_true")
    ap.add_argument("--screenshot", default="")
    a = ap.parse_args()
    sc = Scenario()
    twin = replace(sc.controller, observer="off") if a.twin else None
    runner = Runner(sc, twin=twin)
    port = free_port()
    app = serve(runner, port=port)
    url = f"http://127.0.0.1:{port}/"
    frames = [0] * a.clients
    with sync_playwright() as pw, tempfile.TemporaryDirectory() as udd:
        ctx = pw.chromium.launch_persistent_context(udd, executable_path=CHROMIUM, headless=True,
                                                    args=FLAGS, viewport={"width": 1280, "height": 800})
        pages = []
        for i in range(a.clients):
            page = ctx.new_page()

            def on_ws(ws: object, i: int = i) -> None:
                ws.on("framereceived", lambda _: frames.__setitem__(i, frames[i] + 1))  # type: ignore[attr-defined]

            page.on("websocket", on_ws)
            page.goto(url)
            pages.append(page)
        for page in pages:
            page.get_by_text("sim time").first.wait_for(timeout=90_000)
        print(f"{a.clients} clients connected: {len(app.server.get_clients())}; twin={a.twin}", flush=True)
        if a.screenshot:
            pages[0].wait_for_timeout(3000)
            pages[0].screenshot(path=a.screenshot)
        f0 = list(frames)
        o0, t_sim0, p0 = runner.overruns, runner.snapshot.t, app.frames
        w0 = time.perf_counter()
        changes = [0] * a.clients
        last = [""] * a.clients
        while time.perf_counter() - w0 < a.seconds:
            for i, page in enumerate(pages):
                m = SIM_TIME.search(page.locator("body").inner_text(timeout=10_000))
                s = m.group(1) if m else ""
                if s != last[i]:
                    changes[i] += 1
                    last[i] = s
            time.sleep(0.1)
        wall = time.perf_counter() - w0
        sim = runner.snapshot.t - t_sim0
        print(f"wall {wall:.1f} s, sim {sim:.3f} s, real-time factor {sim / wall:.4f}, "
              f"tick overruns {runner.overruns - o0}, server frames {(app.frames - p0) / wall:.1f} Hz")
        for i in range(a.clients):
            print(f"client {i}: websocket frames {(frames[i] - f0[i]) / wall:.1f} Hz, "
                  f"status changes seen {changes[i] / wall:.1f} Hz (sampled at <= 10 Hz)")
        ctx.close()
    app.stop()
    app.server.stop()
    runner.close()


if __name__ == "__main__":
    main()
