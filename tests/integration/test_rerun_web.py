"""``lfd view --web`` in a real browser: the system's chromium, driven by Playwright with the
software rasteriser (no browser download, no GPU), opens the served recording and draws the
3-D view (the right instrument's shaft and tip in red), not a blank or welcome screen. Every
request that would leave 127.0.0.1 is blocked. The servers listen on 127.0.0.1 only."""

from __future__ import annotations

import base64
import io
import shutil
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from node_procs import REPO, free_port, stop_process

from runtime.bus.messages import SessionEvent, SlaveState, encode
from runtime.recording import SessionWriter, make_session_metadata

pytestmark = pytest.mark.timeout(240)

CHROMIUM = shutil.which("chromium")
FLAGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 960, "height": 600}
PORT = np.array([0.16, 0.0, 0.03])


def _session(path: Path, n: int = 2000) -> None:
    """A recorded demonstration of the right instrument sweeping in 3-D (1 kHz stamps)."""
    t0 = 10**12
    with SessionWriter(path, make_session_metadata(prefix="lfd", task="touch_and_return")) as w:
        w.write("lfd/session/event", encode(SessionEvent(event="demo_start", stamp_ns=t0)), t0)
        for i in range(n):
            tip = np.array([0.04 * np.cos(i / 300), 0.03 * np.sin(i / 200), 0.01])
            msg = SlaveState(
                arm="right",
                position=tuple(tip),
                joint_positions=(0.0, 0.0, float(np.linalg.norm(tip - PORT))),
                setpoint_position=tuple(tip),
                stamp_ns=t0 + i * 1_000_000,
            )
            w.write("lfd/slave/right/measured_cp", encode(msg), msg.stamp_ns)


def _listeners(port: int) -> list[str]:
    """Local addresses listening on TCP ``port`` (from ``ss``)."""
    out = subprocess.run(["ss", "-ltnH"], capture_output=True, text=True, timeout=10).stdout
    return [f[3] for f in (line.split() for line in out.splitlines()) if f[3].endswith(f":{port}")]


def _red_pixels(png: bytes) -> int:
    """Pixels of the 3-D view (left part, below the top bar) drawn in the right arm's red."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    view = img[60:540, 20:540]
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    return int(((r > 150) & (g < 110) & (b < 110)).sum())


def _serve(tmp_path: Path) -> tuple[subprocess.Popen, str, int, int]:
    """``lfd view --web`` on a recorded session: the process, its URL and its two ports,
    once both listen."""
    _session(tmp_path / "demo_000.mcap")
    web, grpc = free_port(), free_port()
    cmd = [sys.executable, "-m", "runtime.cli.main", "view", "--web", str(tmp_path),
           "--web-port", str(web), "--grpc-port", str(grpc),
           "--port", "right=0.16,0,0.03"]  # fmt: skip
    log = (tmp_path / "view.log").open("w")
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=log, text=True)
    log.close()
    url = ""
    while "serving on" not in url:
        url = proc.stdout.readline() if proc.stdout else ""
        if not url and proc.poll() is not None:
            raise AssertionError((tmp_path / "view.log").read_text())
    url = url.split("serving on ")[1].split()[0]
    deadline = time.monotonic() + 30
    while not (_listeners(web) and _listeners(grpc)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return proc, url, web, grpc


def test_the_web_viewer_is_served_on_loopback_only(tmp_path: Path) -> None:
    """The short version (no browser): both servers listen on 127.0.0.1 only, the page is the
    Rerun web viewer and it is pointed at the local gRPC proxy."""
    proc, url, web, grpc = _serve(tmp_path)
    try:
        assert {a.rsplit(":", 1)[0] for a in _listeners(web) + _listeners(grpc)} == {"127.0.0.1"}
        proxy = urllib.parse.unquote(url)
        assert url.startswith(f"http://127.0.0.1:{web}") and f"127.0.0.1:{grpc}" in proxy, url
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=30) as reply:
            page = reply.read().decode("utf-8", "replace")
        assert reply.status == 200 and "wasm" in page.lower(), page[:500]
    finally:
        stop_process(proc, timeout=20)


@pytest.mark.slow  # the software rasteriser takes 20 s idle, 100 s and more on a loaded VM
@pytest.mark.skipif(CHROMIUM is None, reason="no system chromium (make test installs it as root)")
def test_the_web_viewer_draws_the_3d_view(tmp_path: Path) -> None:
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (dev extra) missing")
    proc, url, web, grpc = _serve(tmp_path)
    try:
        assert {a.rsplit(":", 1)[0] for a in _listeners(web) + _listeners(grpc)} == {"127.0.0.1"}
        shots = _browse(sync_api, url, tmp_path)
    finally:
        stop_process(proc, timeout=20)
    assert shots, "no screenshot"
    assert _red_pixels(shots[-1]) > 100, f"3-D view not drawn; see {tmp_path}/shot.png"


def _browse(sync_api: object, url: str, tmp: Path) -> list[bytes]:
    """Screenshots of ``url`` until the 3-D view is drawn (or 150 s: the software rasteriser
    needs about 20 s on an idle machine, several times more on a loaded one)."""
    shots: list[bytes] = []
    with sync_api.sync_playwright() as pw:  # type: ignore[attr-defined]
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        try:
            page = browser.new_page(viewport=VIEWPORT)
            page.route(
                "**/*",
                lambda route: (
                    route.continue_()
                    if route.request.url.startswith("http://127.0.0.1")
                    else route.abort()
                ),
            )
            page.goto(url, timeout=120_000)
            cdp = page.context.new_cdp_session(page)
            deadline = time.monotonic() + 150
            while time.monotonic() < deadline:
                time.sleep(3)
                shot = cdp.send("Page.captureScreenshot", {"format": "png"})
                png = base64.b64decode(shot["data"])
                shots.append(png)
                (tmp / "shot.png").write_bytes(png)
                if _red_pixels(png) > 100:
                    break
        finally:
            browser.close()
    return shots
