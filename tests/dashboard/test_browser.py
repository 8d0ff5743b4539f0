"""A real browser: headless Chromium loads the dashboard's web viewer; the page shows the robot and the plots.

Needs the Debian package `chromium` (/usr/bin/chromium; tools/test.sh installs it when it runs
as root with apt). WebGL comes from SwiftShader (no GPU).
"""

from __future__ import annotations

import io
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from ._helpers import free_port, load_tool

CHROMIUM = Path("/usr/bin/chromium")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="needs Chromium (Debian package chromium): apt-get install chromium"
    ),
]


def _region_stats(png: bytes, box: tuple[float, float, float, float]) -> dict[str, float]:
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    w, h = img.size
    crop = img.crop((int(box[0] * w), int(box[1] * h), int(box[2] * w), int(box[3] * h)))
    out = io.BytesIO()
    crop.save(out, format="PNG")
    return load_tool("web_screenshot").image_stats(out.getvalue())


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def test_the_web_viewer_shows_the_robot_and_the_plots(recording, tmp_path):
    shot = load_tool("web_screenshot")
    web, grpc = free_port(), free_port()
    cmd = [sys.executable, "-m", "shs_runtime.dashboard.cli", "--recording", str(recording), "--web",
           "--web-port", str(web), "--grpc-port", str(grpc), "--duration", "300"]  # fmt: skip
    dash = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    try:
        assert dash.stderr is not None
        first = dash.stderr.readline()
        assert "web viewer at http://localhost:" in first, first
        url = first.split("web viewer at", 1)[1].strip()
        for line in dash.stderr:  # the whole recording is logged before the page is opened
            if "serving until Ctrl-C" in line:
                break
        png_path = tmp_path / "dashboard.png"
        stats = shot.capture(url, png_path, wait_s=8.0, timeout_s=90.0)
        png = png_path.read_bytes()
        assert shot.looks_drawn(stats), stats
        robot = _region_stats(png, (0.02, 0.15, 0.40, 0.62))  # the 3D view: robot, panels, arrows
        plots = _region_stats(png, (0.43, 0.05, 0.98, 0.70))  # the time series
        assert robot["colours"] > 300 and robot["non_background"] > 0.05, robot
        assert plots["colours"] > 300 and plots["non_background"] > 0.05, plots
    finally:
        dash.send_signal(signal.SIGTERM)
        try:
            rc = dash.wait(30)
        except subprocess.TimeoutExpired:
            dash.kill()
            rc = dash.wait()
    assert rc == 0
    assert _port_free(web) and _port_free(grpc)  # the viewer child went with it
