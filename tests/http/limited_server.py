"""Run a MetricsServer on 127.0.0.1 in this process (started by the tests under ``prlimit --nofile=1024``)
while a thread keeps opening new sockets, as a camera reconnecting would.

Prints ``port <n>`` once listening; on the stdin line ``report`` prints ``opened <n> failed <n> <errors>``."""

from __future__ import annotations

import socket
import sys
import threading

from prometheus_client import CollectorRegistry, Gauge

from edgeagent.http import MetricsServer


def main() -> int:
    # What the daemon holds besides the endpoint: the database and its WAL, the model files, the log, the
    # camera streams (about 40 on a 6-camera site PC).
    held = [open("/dev/null", "rb") for _ in range(40)]  # noqa: SIM115 - held for the process' life
    registry = CollectorRegistry()
    Gauge("edgeagent_probe", "a fixed gauge", registry=registry).set(1)
    server = MetricsServer("127.0.0.1:0", registry, lambda: {"ok": True})
    server.start()
    counts = {"opened": 0, "failed": 0}
    errors: list[str] = []
    stop = threading.Event()

    def reconnect() -> None:
        # A camera's reconnect: a new socket (and a file) every 5 ms; each must open.
        while not stop.wait(0.005):
            try:
                with socket.socket(socket.AF_INET, socket.SOCK_STREAM), open("/dev/null", "rb"):
                    counts["opened"] += 1
            except OSError as exc:
                counts["failed"] += 1
                if len(errors) < 3:
                    errors.append(f"{type(exc).__name__}:{exc.errno}")

    opener = threading.Thread(target=reconnect, daemon=True)
    opener.start()
    print("port", server.address[1], flush=True)
    for line in sys.stdin:
        if line.strip() == "report":
            print("opened", counts["opened"], "failed", counts["failed"], *errors, flush=True)
            break
    stop.set()
    opener.join(timeout=5)
    server.stop()
    for f in held:
        f.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
