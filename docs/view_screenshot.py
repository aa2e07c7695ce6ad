"""Screenshot of a ``robkinet view`` page in headless Chromium (docs/view.md, "Screenshots").

Serves ``robkinet view``'s page for the shipped sampler NAME on a free loopback port (a
:class:`robkinet.view.SamplerView`, as ``robkinet view --pretrained NAME`` does), answers the
held-out target ``--target-seed`` twice (the page's latency is then a warm call's), opens the
page in headless Chromium (WebGL on the CPU through SwiftShader), waits for the meshes to arrive
over the websocket, removes viser's "Software WebGL rendering detected" notice and saves
``Page.captureScreenshot`` (DevTools protocol) as a PNG. Needs the ``view`` extra, Debian's
``chromium`` and the ``websockets`` package (a dependency of viser).

Usage: python docs/view_screenshot.py --pretrained panda-shelf --out docs/img/view_panda_shelf.png
       [--target-seed 0] [--camera X Y Z --look-at X Y Z] [--wait 20] [--size 1200x800]
       [--chromium /usr/bin/chromium]
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import socket
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

#: removes the notice viser shows without a GPU (it covers the page's top-left corner)
REMOVE_NOTICE = """
for (const el of [...document.querySelectorAll('*')]) {
  if (el.children.length === 0 && el.textContent.includes('Software WebGL')) {
    let n = el;
    while (n.parentElement && !/Notification-root/.test(n.className)) n = n.parentElement;
    (n.parentElement ? n : el).remove();
  }
}
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def capture(ws_url: str, wait: float, width: int, height: int) -> bytes:
    import websockets

    async with websockets.connect(ws_url, max_size=64 * 2**20) as ws:
        ids = iter(range(1, 1_000_000))

        async def call(method: str, **params):
            i = next(ids)
            await ws.send(json.dumps({"id": i, "method": method, "params": params}))
            while True:
                msg = json.loads(await ws.recv())
                if msg.get("id") == i:
                    return msg.get("result", {})

        # the page's own size (a headless window's size counts the browser's frame too)
        await call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                   deviceScaleFactor=1, mobile=False)
        await asyncio.sleep(wait)
        await call("Runtime.evaluate", expression=REMOVE_NOTICE)
        await asyncio.sleep(1.0)
        shot = await call("Page.captureScreenshot", format="png")
        return base64.b64decode(shot["data"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pretrained", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--wait", type=float, default=20.0, help="seconds for the meshes to load")
    ap.add_argument("--size", default="1200x800")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    ap.add_argument("--target-seed", type=int, default=0, help="held-out target shown [0: the "
                    "page's first target]")
    ap.add_argument("--camera", type=float, nargs=3, help="camera position (world, m) [the page's]")
    ap.add_argument("--look-at", type=float, nargs=3, help="camera target (world, m) [the page's]")
    args = ap.parse_args()
    import torch

    import robkinet as rk
    from robkinet.view import SamplerView

    debug = free_port()
    view = SamplerView(rk.pretrained(args.pretrained), host="127.0.0.1", port=0)
    browser = None
    try:
        T = view.scenario.sample_targets(1, seed=args.target_seed, dtype=torch.float64)
        for _ in range(2):
            answer = view.update(T)
        print(f"{view.url}: {args.pretrained}, target seed {args.target_seed}, answer "
              f"{'ok' if answer.ok else 'failed'}")
        if args.camera:
            view.server.initial_camera.position = tuple(args.camera)
        if args.look_at:
            view.server.initial_camera.look_at = tuple(args.look_at)
        with tempfile.TemporaryDirectory() as profile:
            browser = subprocess.Popen(
                [args.chromium, "--headless", "--no-sandbox", f"--remote-debugging-port={debug}",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--hide-scrollbars",
                 f"--window-size={args.size.replace('x', ',')}", f"--user-data-dir={profile}",
                 f"{view.url}/"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for _ in range(100):
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{debug}/json", timeout=2) as r:
                        pages = [t for t in json.load(r) if t["type"] == "page"]
                    if pages:
                        break
                except OSError:
                    pass
                time.sleep(0.2)
            else:
                raise SystemExit("Chromium's DevTools endpoint did not answer")
            width, height = (int(v) for v in args.size.split("x"))
            png = asyncio.run(capture(pages[0]["webSocketDebuggerUrl"], args.wait, width, height))
            browser.terminate()
            browser.wait(10)
    finally:
        if browser is not None and browser.poll() is None:
            browser.kill()
        view.stop()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_bytes(png)
    print(f"wrote {args.out} ({len(png)} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
