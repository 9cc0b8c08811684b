"""A minimal page for benchmarks and tests: it connects to a live view's websocket as
viser's web client does, decodes what arrives (the status text, the frames' bytes), can
read slowly (a page slower than the run), and clicks buttons by sending the message the
browser sends. It draws nothing. Run as a program it is a page in its own process:

    python -m hidem.view.probe URL --seconds 20 [--slow 1.0] [--click UUID --expect TEXT]

and prints one JSON line (messages, bytes, frames, statuses seen, click round trips
[ms]). The wire format is viser's (zstd-compressed msgpack followed by raw array bytes);
it is that of the viser version installed, which this module checks.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import Optional

__all__ = ["Probe"]


class Probe:
    """A page connected to ``url`` (http://host:port of a LiveView). ``slow`` [s]: wait
    this long before reading each websocket message (0: read at once)."""

    def __init__(self, url: str, slow: float = 0.0):
        import viser  # noqa: PLC0415
        import websockets.sync.client as wsc  # noqa: PLC0415
        self.slow = float(slow)
        ws_url = url.replace("http://", "ws://").replace("https://", "wss://")
        self._ws = wsc.connect(ws_url, subprotocols=[f"viser-v{viser.__version__}"],
                               max_size=None, open_timeout=20)
        self.messages = 0
        self.bytes = 0
        self.frames = 0                 # websocket messages carrying a point cloud
        self.contents: dict = {}        # GUI uuid -> its last markdown content
        self.labels: dict = {}          # label -> GUI uuid (buttons, inputs)
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._closed = False
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        self._send_camera()

    def _send_camera(self) -> None:
        """viser counts a connection as a page once it has reported its camera."""
        import msgspec  # noqa: PLC0415
        self._ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0),
            "position": (0.0, -1.0, 0.5), "fov": 1.0, "near": 0.01, "far": 100.0,
            "image_height": 600, "image_width": 800, "look_at": (0.0, 0.0, 0.0),
            "up_direction": (0.0, 0.0, 1.0)}))

    def _read(self) -> None:
        import msgspec  # noqa: PLC0415
        import zstandard  # noqa: PLC0415
        dz = zstandard.ZstdDecompressor()
        while not self._closed:
            if self.slow:
                time.sleep(self.slow)
            try:
                raw = self._ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            except Exception:
                return
            n_inner = int.from_bytes(raw[:8], "little")
            n_comp = int.from_bytes(raw[8:16], "little")
            inner = msgspec.msgpack.decode(dz.decompress(raw[16:16 + n_comp],
                                                         max_output_size=n_inner))
            frame = False
            with self._changed:
                self.messages += 1
                self.bytes += len(raw)
                for m in inner.get("messages", ()):
                    t = m.get("type", "")
                    if "PointCloud" in t or (t == "SceneNodeUpdateMessage"
                                             and "points" in (m.get("updates") or {})):
                        frame = True
                    props = m.get("props") or {}
                    if isinstance(props, dict) and "label" in props and "uuid" in m:
                        self.labels[props["label"]] = m["uuid"]
                    if isinstance(props, dict) and "_markdown" in props and "uuid" in m:
                        self.contents[m["uuid"]] = props["_markdown"]
                    if t == "GuiUpdateMessage" and "_markdown" in (m.get("updates") or {}):
                        self.contents[m["uuid"]] = m["updates"]["_markdown"]
                if frame:
                    self.frames += 1
                self._changed.notify_all()

    def uuid(self, label: str, timeout: float = 20.0) -> str:
        """The uuid of the GUI element labelled ``label`` (waits until it has arrived)."""
        t_end = time.monotonic() + timeout
        with self._changed:
            while label not in self.labels:
                left = t_end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no GUI element {label!r} arrived in {timeout} s "
                                       f"(have {sorted(self.labels)})")
                self._changed.wait(left)
            return self.labels[label]

    def click(self, label: str) -> float:
        """Click the button ``label`` as the browser does; returns the time sent
        (time.perf_counter)."""
        import msgspec  # noqa: PLC0415
        uuid = self.uuid(label)
        msg = {"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}}
        t = time.perf_counter()
        self._ws.send(msgspec.msgpack.encode(msg))
        return t

    def wait_for_text(self, text: str, timeout: float = 30.0) -> Optional[float]:
        """Wait until some markdown on the page contains ``text``; the time it arrived
        (time.perf_counter), or None after ``timeout`` s."""
        t_end = time.monotonic() + timeout
        with self._changed:
            while not any(text in c for c in self.contents.values()):
                left = t_end - time.monotonic()
                if left <= 0:
                    return None
                self._changed.wait(left)
        return time.perf_counter()

    def close(self) -> None:
        """Close the connection (as a closed tab does)."""
        self._closed = True
        try:
            self._ws.close()
        except Exception:
            pass
        self._thread.join(timeout=5)


def main(argv=None) -> int:
    """The probe as a program (its own process, like a browser): one JSON line out."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("url")
    ap.add_argument("--seconds", type=float, default=10.0, help="how long to stay")
    ap.add_argument("--slow", type=float, default=0.0, help="s to wait before each read")
    ap.add_argument("--click", default=None, help="label of a button to click in turns")
    ap.add_argument("--expect", nargs=2, default=None, metavar=("AFTER_1ST", "AFTER_2ND"),
                    help="texts the page shows after the 1st and the 2nd click")
    ap.add_argument("--clicks", type=int, default=6)
    a = ap.parse_args(argv)
    p = Probe(a.url, slow=a.slow)
    t_end = time.monotonic() + a.seconds
    trips = []
    if a.click:
        p.wait_for_text(a.expect[1], timeout=30)  # the state before the first click
        for k in range(a.clicks):
            want = a.expect[k % 2]
            time.sleep(0.3)
            t0 = p.click(a.click)
            t1 = p.wait_for_text(want, timeout=30)
            if t1 is None:
                break
            trips.append(1e3 * (t1 - t0))
    while time.monotonic() < t_end:
        time.sleep(0.1)
    p.close()
    print(json.dumps({"messages": p.messages, "bytes": p.bytes, "frames": p.frames,
                      "roundtrip_ms": trips}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
