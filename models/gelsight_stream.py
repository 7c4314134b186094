"""The twin's GelSight Mini as the device delivers it: a 3280x2464 Motion-JPEG stream.

``MjpegStreamServer`` serves JPEG frames as ``multipart/x-mixed-replace`` over HTTP on a
loopback address, at the Mini's frame rate, so that the real driver
(``estac.tactile.gelsight.GelSightMini`` with ``device=server.url``) reads the twin through
the code it runs on the device: OpenCV's FFMPEG backend opens the URL (FFmpeg's mpjpeg
demuxer) and, with ``CAP_PROP_FORMAT = -1``, hands out each part's JPEG bytes unchanged, as
V4L2 hands out the device's MJPG buffers; the driver decodes them at 1/8 scale and its grabber
thread keeps only the newest. A video file would not do: it replays every frame in order, so
the grabber and its dropped frames are never exercised.

Like a camera, the server has one producer: a thread calls ``frame_source()`` once per frame
period and publishes the result; every client is sent the newest frame it has not had yet.
``frame_source`` returns JPEG bytes (``encode_device_frame`` makes them from a gel image), or
None when it has no more: the stream then ends, as an unplugged camera's does.

Example::

    with MjpegStreamServer(frames_in_order(jpegs)) as server, \\
            GelSightMini(GelSightMiniConfig(device=server.url)) as sensor:
        frame = sensor.read()
"""

from __future__ import annotations

import http.server
import ipaddress
import logging
import threading
import time
from collections.abc import Callable, Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from estac.tactile.gelsight import GelSightMiniConfig

__all__ = [
    "MINI_FPS",
    "MINI_JPEG_QUALITY",
    "MINI_STREAM_SIZE_PX",
    "MjpegStreamServer",
    "encode_device_frame",
    "frames_in_order",
]

log = logging.getLogger(__name__)

_MINI = GelSightMiniConfig()
MINI_STREAM_SIZE_PX = (_MINI.capture_width_px, _MINI.capture_height_px)  # (w, h): 3280x2464
MINI_FPS = _MINI.fps  # the Mini's frame rate in its MJPG mode, Hz
MINI_JPEG_QUALITY = 80  # as the twin's JPEG artefacts assume (SimGelSightConfig.jpeg_quality)
BOUNDARY = "estacframe"
CLIENT_SEND_TIMEOUT_S = 2.0  # a client that stops reading is dropped this soon
_WAIT_SLICE_S = 0.05  # how often waiting threads look at the stop flag

FrameSource = Callable[[], bytes | None]


def encode_device_frame(
    image: NDArray, size_px: tuple[int, int] = MINI_STREAM_SIZE_PX,
    quality: int = MINI_JPEG_QUALITY,
) -> bytes:
    """A gel image (grey or BGR, any size) as one frame of the Mini's stream: resized to
    ``size_px`` (w, h) and encoded as a colour baseline JPEG with 4:2:2 chroma, the UVC MJPG
    layout. The twin renders 320x240; this puts it back at the size the driver expects."""
    if not 1 <= quality <= 100:
        raise ValueError(f"JPEG quality must be 1..100, got {quality}")
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"a uint8 grey or BGR image is expected, got {image.dtype} {image.shape}")
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if (image.shape[1], image.shape[0]) != tuple(size_px):
        image = cv2.resize(image, tuple(size_px), interpolation=cv2.INTER_CUBIC)
    ok, encoded = cv2.imencode(".jpg", image, [
        cv2.IMWRITE_JPEG_QUALITY, int(quality),
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
    ])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return encoded.tobytes()


def frames_in_order(frames: Sequence[bytes]) -> FrameSource:
    """A frame source that gives ``frames`` once each, in order, then None (end of stream)."""
    remaining = iter(list(frames))
    return lambda: next(remaining, None)


def loopback_host(host: str) -> str:
    """``host`` if it is an IPv4 loopback address (127.0.0.0/8), else ``ValueError``: the twin's
    stream is for this machine only."""
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"the stream binds to a 127.x.y.z address, got {host!r}") from None
    if address.version != 4 or not address.is_loopback:
        raise ValueError(f"the stream binds to a 127.x.y.z address only, got {host!r}")
    return host


class _Newest:
    """The newest published frame, its sequence number, and whether the stream has ended."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.data: bytes | None = None
        self.seq = 0
        self.ended = False

    def publish(self, data: bytes | None) -> None:
        with self.cond:
            if data is None:
                self.ended = True
            else:
                self.data, self.seq = data, self.seq + 1
            self.cond.notify_all()

    def newer_than(self, seq: int, timeout_s: float) -> tuple[bytes | None, int, bool]:
        """``(frame, its seq, ended)``: the newest frame once it is newer than ``seq``, or
        ``(None, seq, ended)`` when none came within ``timeout_s``."""
        with self.cond:
            self.cond.wait_for(lambda: self.seq > seq or self.ended, timeout=timeout_s)
            if self.seq > seq:
                return self.data, self.seq, self.ended
            return None, seq, self.ended


class _Handler(http.server.BaseHTTPRequestHandler):
    server: _StreamHTTPServer
    timeout = CLIENT_SEND_TIMEOUT_S  # socket timeout: a stuck send raises instead of blocking

    def do_GET(self) -> None:
        if self.path.split("?")[0] != self.server.stream_path:
            self.send_error(404, f"the stream is at {self.server.stream_path}")
            return
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache, no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        newest, sent = self.server.newest, 0
        try:
            while not self.server.stopping.is_set():
                data, sent, ended = newest.newer_than(sent, _WAIT_SLICE_S)
                if data is None:
                    if ended:
                        return  # the source has no more frames: end the stream
                    continue
                self.wfile.write(
                    f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                    f"Content-Length: {len(data)}\r\n\r\n".encode("ascii") + data + b"\r\n"
                )
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            return  # the client went away or stopped reading

    def log_message(self, format: str, *args: object) -> None:
        log.debug("gelsight stream: " + format, *args)


class _StreamHTTPServer(http.server.ThreadingHTTPServer):
    daemon_threads = False
    block_on_close = True  # server_close() joins every client thread

    def __init__(self, address: tuple[str, int], stream_path: str) -> None:
        super().__init__(address, _Handler)
        self.stream_path = stream_path
        self.newest = _Newest()
        self.stopping = threading.Event()


class MjpegStreamServer:
    """An MJPEG stream of ``frame_source``'s frames at ``url``, while in a ``with`` block.

    ``host`` must be a 127.x.y.z address; ``port`` 0 picks a free one (see ``port``).
    ``fps``: frames published per second (the source is called at that rate; a slower
    source lowers it). On exit the producer stops, clients are disconnected and every thread
    the server started is joined.
    """

    def __init__(
        self, frame_source: FrameSource, *, host: str = "127.0.0.1", port: int = 0,
        fps: float = MINI_FPS, path: str = "/stream.mjpg",
    ) -> None:
        self._host = loopback_host(host)
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port}")
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        if not path.startswith("/"):
            raise ValueError(f"path must start with '/', got {path!r}")
        self._source, self._port, self._fps, self._path = frame_source, port, fps, path
        self._httpd: _StreamHTTPServer | None = None
        self._threads: list[threading.Thread] = []
        self.frames_published = 0
        self._stalled = threading.Event()

    def stall(self) -> None:
        """Publish no more frames while keeping every connection open: a camera that hangs
        (the driver's reads time out), unlike the end of the stream (an unplugged one)."""
        self._stalled.set()

    @property
    def port(self) -> int:
        """The bound port (known once started)."""
        if self._httpd is None:
            raise RuntimeError("the stream is not running")
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        """What ``GelSightMiniConfig(device=...)`` takes."""
        return f"http://{self._host}:{self.port}{self._path}"

    @property
    def running(self) -> bool:
        return any(thread.is_alive() for thread in self._threads)

    def start(self) -> None:
        if self._httpd is not None:
            raise RuntimeError("the stream is already running")
        self._httpd = _StreamHTTPServer((self._host, self._port), self._path)
        self._threads = [
            threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.05},
                             name="gelsight-stream-http"),
            threading.Thread(target=self._produce, name="gelsight-stream-frames"),
        ]
        for thread in self._threads:
            thread.start()
        log.info("GelSight twin stream at %s, %.1f fps", self.url, self._fps)

    def stop(self) -> None:
        httpd = self._httpd
        if httpd is None:
            return
        httpd.stopping.set()
        httpd.shutdown()  # serve_forever returns
        httpd.server_close()  # closes the socket, joins the client threads
        for thread in self._threads:
            thread.join()
        self._httpd, self._threads = None, []

    def __enter__(self) -> MjpegStreamServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _produce(self) -> None:
        """One frame per period on a fixed schedule; a late frame restarts the schedule."""
        assert self._httpd is not None
        httpd, period_s = self._httpd, 1.0 / self._fps
        next_s = time.monotonic()
        while not httpd.stopping.wait(max(0.0, next_s - time.monotonic())):
            if self._stalled.is_set():
                next_s = time.monotonic() + period_s
                continue
            data = self._source()
            httpd.newest.publish(data)
            if data is None:
                return
            self.frames_published += 1
            next_s += period_s
            if next_s < time.monotonic() - period_s:
                next_s = time.monotonic()
