"""Serve mode end to end: a live session watched in Rerun's web viewer in headless Chromium.

The test logs a small session of its own (ticks at about 30 Hz, metrics per iteration) through
:class:`controller.telemetry.Telemetry` in ``serve`` mode, opens :attr:`Telemetry.viewer_url` in
Debian's Chromium (``scripts/ensure_chromium.sh`` installs it) and keeps a screenshot in
``test-artifacts/web_viewer.png``, with the list of requests the page made beside it.

Chromium is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``: requests
on fd 3, replies on fd 4, NUL-separated JSON), because the plain ``--screenshot`` flag shoots
before the viewer's WebAssembly has started. Every host name except 127.0.0.1 is made
unresolvable (``--host-resolver-rules``), so the viewer has to load offline: its files must come
from the wheel, served by the SDK on this machine.
"""

from __future__ import annotations

import base64
import fcntl
import io
import json
import os
import select
import shutil
import socket
import subprocess
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import pytest
from PIL import Image

from controller.telemetry import Telemetry, TelemetryConfig
from kstpy.models import load_model

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
WIDTH, HEIGHT = 1280, 800

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(), reason="Chromium missing: run scripts/ensure_chromium.sh"
)


class _DevTools:
    """Chromium headless, driven over the DevTools protocol on a pipe."""

    def __init__(self, profile: Path) -> None:
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        # Chromium reads the pipe on fd 3 and writes on fd 4. Bash moves the two ends there
        # just before exec (no preexec_fn, which is unsafe with Rerun's threads running); both
        # ends are first copied above 9 so that they cannot be 3 or 4 already.
        read_end = fcntl.fcntl(to_browser_r, fcntl.F_DUPFD, 10)
        write_end = fcntl.fcntl(from_browser_w, fcntl.F_DUPFD, 10)
        for fd in (to_browser_r, from_browser_w):
            os.close(fd)
        redirect = f'exec "$0" "$@" 3<&{read_end} 4>&{write_end}'
        self._process = subprocess.Popen(
            [
                "/bin/bash",
                "-c",
                redirect,
                str(CHROMIUM),
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--enable-unsafe-swiftshader",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
                f"--user-data-dir={profile}",
                f"--window-size={WIDTH},{HEIGHT}",
                "--remote-debugging-pipe",
                "about:blank",
            ],
            pass_fds=(read_end, write_end),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(read_end)
        os.close(write_end)
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict[str, Any]] = []

    def call(
        self, method: str, params: dict[str, Any] | None = None, session: str | None = None
    ) -> dict[str, Any]:
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if session is not None:
            message["sessionId"] = session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + 60.0
        while True:
            while b"\0" in self._buffer:
                raw, self._buffer = self._buffer.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._next_id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    result: dict[str, Any] = reply["result"]
                    return result
                if reply.get("method", "").startswith("Network."):
                    self.events.append(reply)
            ready, _, _ = select.select([self._from_browser], [], [], deadline - time.monotonic())
            if not ready:
                raise TimeoutError(f"{method}: no reply from Chromium in 60 s")
            chunk = os.read(self._from_browser, 1 << 20)
            if not chunk:
                raise ConnectionError("Chromium closed the DevTools pipe")
            self._buffer += chunk

    def close(self) -> None:
        try:
            self.call("Browser.close")
        except (OSError, RuntimeError, TimeoutError, ConnectionError):
            self._process.kill()
        self._process.wait(timeout=30)
        os.close(self._to_browser)
        os.close(self._from_browser)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def _shows_the_viewer(png: bytes) -> bool:
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)
    colours = len(np.unique(pixels.reshape(-1, 3), axis=0))
    # The loading page is one flat colour and a faint line of text (std about 2, under 10
    # colours); the viewer with its plots and the shaded arm has thousands.
    return bool(pixels.std() > 20.0 and colours > 500)


@pytest.fixture
def live_session(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Telemetry]:
    """A serve-mode session fed by a loop of its own at about 30 Hz, 1 s iterations."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg-config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg-data"))
    model = load_model()
    config = TelemetryConfig(mode="serve", grpc_port=_free_port(), web_port=_free_port())
    telemetry = Telemetry(config, model=model, recording_id="web-viewer-test")
    telemetry.start()
    assert telemetry.active
    stop = threading.Event()
    home = np.asarray(model.homes["rehab"])

    def control_loop() -> None:
        n = 0
        while not stop.is_set():
            k, i = divmod(n, 30)
            desired = home + 0.4 * np.sin(2 * np.pi * i / 30 + np.arange(7))
            measured = desired + 0.02 * np.exp(-k / 3) * np.cos(i / 3)
            telemetry.tick(k, i, desired, measured, n / 30)
            if i == 29:
                telemetry.iteration(k, {"max_abs_error_rad": [0.02 * np.exp(-k / 3)] * 7})
                telemetry.event("iteration.finished", k=k, max_abs_error_rad=0.02 * np.exp(-k / 3))
            n += 1
            stop.wait(1 / 30)

    loop = threading.Thread(target=control_loop, name="test-control-loop")
    loop.start()
    yield telemetry
    stop.set()
    loop.join()
    telemetry.close()


def test_web_viewer_shows_the_live_session_offline(live_session: Telemetry, tmp_path: Path) -> None:
    url = live_session.viewer_url
    assert url is not None
    web = urlsplit(url)
    grpc_port = live_session.config.grpc_port
    for asset in ("", "re_viewer.js", "re_viewer_bg.wasm"):
        with urllib.request.urlopen(f"http://{web.netloc}/{asset}", timeout=30) as response:
            assert response.status == 200

    browser = _DevTools(tmp_path / "chromium-profile")
    try:
        target = browser.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = browser.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"
        ]
        browser.call("Network.enable", session=session)
        browser.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False},
            session=session,
        )
        browser.call("Page.navigate", {"url": url}, session=session)
        deadline = time.monotonic() + 120.0
        png = b""
        while time.monotonic() < deadline:
            time.sleep(2.0)
            png = base64.b64decode(
                browser.call("Page.captureScreenshot", {"format": "png"}, session=session)["data"]
            )
            if _shows_the_viewer(png):
                time.sleep(3.0)  # let the plots fill in before the picture that is kept
                png = base64.b64decode(
                    browser.call("Page.captureScreenshot", {"format": "png"}, session=session)[
                        "data"
                    ]
                )
                break
    finally:
        browser.close()

    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "web_viewer.png").write_bytes(png)
    requests = {
        e["params"]["requestId"]: e["params"]["request"]["url"]
        for e in browser.events
        if e["method"] == "Network.requestWillBeSent"
    }
    answered = {
        e["params"]["response"]["url"]: e["params"]["response"]["status"]
        for e in browser.events
        if e["method"] == "Network.responseReceived"
    }
    (ARTIFACTS / "web_viewer_requests.json").write_text(
        json.dumps({"requested": sorted(set(requests.values())), "answered": answered}, indent=2)
    )

    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    assert Image.open(io.BytesIO(png)).size == (WIDTH, HEIGHT)
    assert _shows_the_viewer(png)
    assert answered[f"http://{web.netloc}/re_viewer_bg.wasm"] == 200
    # The page read the live session from the gRPC server of this process.
    assert any(urlsplit(u).port == grpc_port and status == 200 for u, status in answered.items())
    # Offline: nothing came from anywhere but this machine.
    remote = [u for u in answered if u.startswith("http") and urlsplit(u).hostname != "127.0.0.1"]
    assert remote == []
    assert live_session.drops == 0


def test_ensure_chromium_script_is_a_no_op_when_chromium_is_there() -> None:
    script = Path(__file__).resolve().parents[1] / "scripts" / "ensure_chromium.sh"
    bash = shutil.which("bash")
    assert bash is not None
    result = subprocess.run(
        [bash, str(script)], capture_output=True, text=True, check=False, timeout=60
    )
    assert (result.returncode, result.stdout) == (0, "")
