"""A small RTSP server on GStreamer's gst-rtsp-server, run by the *system* Python (PyGObject).

This file is a standalone script: it imports nothing from edgeagent, because it runs under
``/usr/bin/python3`` (Debian's ``python3-gi`` and ``gir1.2-gst-rtsp-server-1.0``), not the project's
virtual environment. :class:`edgeagent.capture.loopback.LoopbackRTSP` starts it.

Each mount ``/NAME`` relays an MPEG-TS stream that an ffmpeg pusher sends over UDP to
``127.0.0.1:PORT`` (H.264, keyframe every second), packetised as RTP by ``rtph264pay``. Clients may use
RTP over TCP (interleaved) or UDP. Debian's rtsp-server-perl was tried first and serves UDP clients
only ("Failed to find client RTP start port in SETUP request" for ``rtsp_transport=tcp``).

Protocol on stdin, one command a line: ``add NAME UDP_PORT`` and ``remove NAME``; the server answers
``ok ...`` on stdout. It prints ``ready PORT`` once listening, and exits when stdin closes, so it can
never outlive the process that started it.
"""

from __future__ import annotations

import argparse
import sys
import threading

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402

LAUNCH = (
    '( udpsrc address=127.0.0.1 port={port} buffer-size=2097152 caps="video/mpegts,systemstream=(boolean)true" '
    "! tsdemux ignore-pcr=true latency=200 ! h264parse ! rtph264pay name=pay0 pt=96 config-interval=1 )"
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--address", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=0, help="RTSP port (0: any free port)")
    args = ap.parse_args()

    Gst.init(None)
    server = GstRtspServer.RTSPServer()
    server.set_address(args.address)
    server.set_service(str(args.port))
    mounts = server.get_mount_points()
    loop = GLib.MainLoop()
    if server.attach(None) == 0:
        print(f"error cannot listen on {args.address}:{args.port}", flush=True)
        return 1
    print(f"ready {server.get_bound_port()}", flush=True)

    def apply(line: str) -> bool:
        parts = line.split()
        if len(parts) == 3 and parts[0] == "add":
            factory = GstRtspServer.RTSPMediaFactory()
            factory.set_launch(LAUNCH.format(port=int(parts[2])))
            factory.set_shared(True)
            # A client that leaves must not stop the media for the others; the source is live anyway.
            factory.set_suspend_mode(GstRtspServer.RTSPSuspendMode.NONE)
            mounts.add_factory("/" + parts[1], factory)
        elif len(parts) == 2 and parts[0] == "remove":
            mounts.remove_factory("/" + parts[1])
        else:
            print(f"error bad command {line!r}", flush=True)
            return False
        print(f"ok {line}", flush=True)
        return False

    def read_stdin() -> None:
        for raw in sys.stdin:
            line = raw.strip()
            if line:
                GLib.idle_add(apply, line)
        GLib.idle_add(loop.quit)

    threading.Thread(target=read_stdin, daemon=True).start()
    loop.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
