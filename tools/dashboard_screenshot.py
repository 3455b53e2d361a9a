"""Start TensorBoard on a finished run's evaluation logs, load it in headless Chromium, save a screenshot.

    python tools/dashboard_screenshot.py runs/smoke/tracking/tensorboard --out docs/media/dashboard.png

The log folder is what ``admitdiff eval --log tensorboard`` (``<results>/tracking/tensorboard``) or
``admitdiff demo`` with a TensorBoard preset writes. Chromium is Debian's package (``apt-get install chromium``);
it runs with the flags this machine's closed network needs (no background networking, no first-run, no
sandbox as root). Prints JSON: the URL, the screenshot and its size.
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, timeout_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise RuntimeError(f"TensorBoard did not answer at {url} within {timeout_s} s")


def screenshot(logdir: Path, out: Path, *, page: str = "#timeseries", size=(1600, 1400), budget_ms: int = 15000) -> dict:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        sys.exit("dashboard_screenshot: needs Debian's chromium (apt-get install chromium)")
    port = _free_port()
    tb = subprocess.Popen([sys.executable, "-m", "tensorboard.main", "--logdir", str(logdir), "--port", str(port),
                           "--host", "127.0.0.1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        url = f"http://127.0.0.1:{port}/"
        _wait_http(url + "data/logdir")
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as profile:
            subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                            f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={budget_ms}",
                            f"--screenshot={out}", url + page], check=True, capture_output=True, timeout=120)
    finally:
        tb.terminate()
        tb.wait(timeout=10)
    return {"url": url + page, "logdir": str(logdir), "screenshot": str(out), "bytes": out.stat().st_size}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("logdir", type=Path, help="TensorBoard log folder")
    ap.add_argument("--out", type=Path, default=Path("docs/media/dashboard.png"), help="PNG to write")
    ap.add_argument("--page", default="#timeseries",
                    help="TensorBoard page: #timeseries (scalars and images together), #scalars, #images")
    args = ap.parse_args()
    print(json.dumps(screenshot(args.logdir, args.out, page=args.page), indent=2))


if __name__ == "__main__":
    main()
