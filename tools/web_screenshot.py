"""Screenshot a web page with headless Chromium, after it has had time to render (WebGL included).

Chromium's `--screenshot` flag captures as soon as the page's load event fires, before a WebAssembly
app such as Rerun's web viewer has fetched its data and drawn anything. This drives Chromium over
the DevTools protocol on a pipe (`--remote-debugging-pipe`: standard library only, no port
opened): open the page, wait, capture, until two captures in a row look alike and are not blank.

    python tools/web_screenshot.py 'http://localhost:9090/?url=...' docs/dashboard.png --wait 20

WebGL without a GPU: SwiftShader through ANGLE (`--use-angle=swiftshader --enable-unsafe-swiftshader`).
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

CHROMIUM = "/usr/bin/chromium"

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--mute-audio",
)


class Browser:
    """Headless Chromium driven over `--remote-debugging-pipe` (fd 3: commands in, fd 4: events out).

    `nice`: run it at this niceness (software WebGL takes every core it can; a real-time process
    on the same machine, such as the sim, should keep its CPU).
    """

    def __init__(self, executable: str = CHROMIUM, width: int = 1600, height: int = 1000, nice: int = 0) -> None:
        self.width, self.height = width, height
        self._profile = tempfile.mkdtemp(prefix="shs-chromium-")
        to_r, self._to_w = os.pipe()
        self._from_r, from_w = os.pipe()

        def wire() -> None:  # in the child, before exec: the pipe ends at the fds Chromium expects
            os.dup2(to_r, 3)
            os.dup2(from_w, 4)
            os.set_inheritable(3, True)  # dup2 onto the same fd keeps close-on-exec
            os.set_inheritable(4, True)

        cmd = [
            *(["nice", "-n", str(nice)] if nice else []),
            executable,
            *FLAGS,
            f"--user-data-dir={self._profile}",
            f"--window-size={width},{height}",
            "--remote-debugging-pipe",
            "about:blank",
        ]
        # Python's own fds are not inheritable (PEP 446): close_fds=False passes only fds 3 and 4.
        with open(os.environ.get("SHS_CHROMIUM_LOG", os.devnull), "wb") as log:
            self.proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=log,
                preexec_fn=wire,  # noqa: PLW1509 - wire() only calls dup2, async-signal-safe
                close_fds=False,
            )
        os.close(to_r)
        os.close(from_w)
        self._buf = b""
        self._id = 0
        self.session: str | None = None

    def send(self, method: str, params: dict[str, Any] | None = None, timeout: float = 60.0) -> dict[str, Any]:
        """One DevTools command; returns its result (raises RuntimeError on an error reply)."""
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if self.session is not None and not method.startswith("Target."):
            msg["sessionId"] = self.session
        os.write(self._to_w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            reply = self._read(deadline)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return dict(reply.get("result", {}))
        raise TimeoutError(f"{method}: no reply in {timeout} s")

    def _read(self, deadline: float) -> dict[str, Any]:
        import select

        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no message from Chromium")
            ready, _, _ = select.select([self._from_r], [], [], left)
            if ready:
                chunk = os.read(self._from_r, 1 << 20)
                if not chunk:
                    raise RuntimeError("Chromium closed the DevTools pipe (did it crash?)")
                self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        return dict(json.loads(raw))

    def open(self, url: str) -> None:
        target = self.send("Target.createTarget", {"url": "about:blank"})
        self.session = self.send("Target.attachToTarget", {"targetId": target["targetId"], "flatten": True})[
            "sessionId"
        ]
        self.send(
            "Emulation.setDeviceMetricsOverride",
            {"width": self.width, "height": self.height, "deviceScaleFactor": 1, "mobile": False},
        )
        self.send("Page.enable")
        self.send("Page.navigate", {"url": url})

    def screenshot(self) -> bytes:
        return base64.b64decode(self.send("Page.captureScreenshot", {"format": "png"})["data"])

    def close(self) -> None:
        try:
            if self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(10)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(10)
        finally:
            os.close(self._to_w)
            os.close(self._from_r)
            shutil.rmtree(self._profile, ignore_errors=True)


def image_stats(png: bytes) -> dict[str, float]:
    """How much a screenshot shows: distinct colours, and the fraction of pixels off the background."""
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    small = img.resize((img.width // 4, img.height // 4))
    pixels = list(small.get_flattened_data() if hasattr(small, "get_flattened_data") else small.getdata())
    background = max(set(pixels), key=pixels.count)
    off = sum(1 for p in pixels if sum(abs(a - b) for a, b in zip(p, background, strict=True)) > 30)
    colours = small.getcolors(maxcolors=1 << 20) or []
    return {"colours": float(len(colours)), "non_background": off / len(pixels)}


def looks_drawn(stats: dict[str, float]) -> bool:
    """Not blank and not a loading screen: many colours, a good part of the page drawn on."""
    return stats["colours"] > 1000 and stats["non_background"] > 0.05


def capture(
    url: str, out: Path, *, wait_s: float = 20.0, timeout_s: float = 60.0, settle: float = 0.01
) -> dict[str, float]:
    """Open `url`, wait at least `wait_s`, then capture every 3 s until two captures in a row look
    drawn and differ in their off-background fraction by less than `settle` (or `timeout_s`
    passed); save the last."""
    browser = Browser()
    try:
        browser.open(url)
        time.sleep(wait_s)
        start = time.monotonic()
        prev: dict[str, float] | None = None
        while True:
            png = browser.screenshot()
            stats = image_stats(png)
            if (
                prev is not None
                and looks_drawn(stats)
                and looks_drawn(prev)
                and abs(stats["non_background"] - prev["non_background"]) < settle
            ):
                break
            if time.monotonic() - start > timeout_s:
                break
            prev = stats
            time.sleep(3.0)
        out.write_bytes(png)
        return stats
    finally:
        browser.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("url")
    p.add_argument("out", type=Path)
    p.add_argument("--wait", type=float, default=20.0, help="seconds before the first capture")
    args = p.parse_args(argv)
    stats = capture(args.url, args.out, wait_s=args.wait)
    print(f"wrote {args.out}: {stats}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
