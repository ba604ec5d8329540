"""First request after start against the following ones, on a fresh live server.

Starts ``uvicorn service.app:app`` (process pool of ``--workers``) on 127.0.0.1, waits
for ``/readyz``, then posts the same request ``2 * workers + 2`` times one after the
other. Requests go to the idle workers in turn, so the first ``workers`` requests are the
first of each worker and the next ones are warm. Prints the latency (client side) and the
worker's ``work`` time (``X-Retarget-Timings``) of each, and the ratio of the first
requests' mean to the warm ones' mean. Repeated ``--runs`` times, a new server each time.

    .venv/bin/python bench/warmup.py [--runs 3] [--workers 2] [--side 512] [--aspect 16:9]
"""

from __future__ import annotations

import argparse
import http.client
import os
import re
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BOUNDARY = "bench-boundary-77a1"


def body_for(image: bytes, fields: dict[str, str]) -> bytes:
    """The multipart form of one request."""
    parts = [f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n{value}\r\n'
             for name, value in fields.items()]
    head = "".join(parts) + (f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="image"; '
                             'filename="a.jpg"\r\nContent-Type: image/jpeg\r\n\r\n')
    return head.encode() + image + f"\r\n--{BOUNDARY}--\r\n".encode()


def start_server(workers: int) -> tuple[subprocess.Popen[bytes], int, float]:
    """A fresh server; (process, port, seconds until /readyz said 200)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = {**os.environ, "RETARGET_WORKERS": str(workers), "RETARGET_QUEUE_SIZE": "8"}
    tic = time.monotonic()
    process = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "service.app:app", "--host", "127.0.0.1",
         "--port", str(port), "--log-level", "warning"], cwd=ROOT, env=env)
    deadline = tic + 180
    while time.monotonic() < deadline:
        try:
            connection = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
            connection.request("GET", "/readyz")
            if connection.getresponse().status == 200:
                return process, port, time.monotonic() - tic
        except OSError:
            pass
        time.sleep(0.05)
    process.terminate()
    raise SystemExit("the service did not get ready")


def one_request(port: int, body: bytes) -> tuple[float, float]:
    """(client latency, worker work time), seconds."""
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=300)
    tic = time.perf_counter()
    connection.request("POST", "/retarget", body=body, headers={
        "Content-Type": f"multipart/form-data; boundary={BOUNDARY}",
        "Content-Length": str(len(body))})
    response = connection.getresponse()
    response.read()
    latency = time.perf_counter() - tic
    if response.status != 200:
        raise SystemExit(f"status {response.status}")
    work = re.search(r"work=([0-9.]+)ms", response.getheader("X-Retarget-Timings") or "")
    connection.close()
    return latency, float(work.group(1)) / 1000 if work else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--side", type=int, default=512, help="photo side, pixels")
    parser.add_argument("--aspect", default="16:9")
    args = parser.parse_args()

    import cv2
    from skimage import data

    from retarget.imageio import encode_image

    photo = cv2.resize(data.astronaut(), (args.side, args.side), interpolation=cv2.INTER_AREA)
    body = body_for(encode_image(photo, "jpeg", quality=90), {"aspect": args.aspect})
    count = 2 * args.workers + 2
    ratios = []
    print(f"{args.side} x {args.side} JPEG to {args.aspect}, {args.workers} workers, "
          f"{count} requests in sequence per fresh server")
    for run in range(args.runs):
        process, port, ready = start_server(args.workers)
        try:
            figures = [one_request(port, body) for _ in range(count)]
        finally:
            process.terminate()
            process.wait(timeout=30)
        first = [latency for latency, _ in figures[:args.workers]]
        warm = [latency for latency, _ in figures[args.workers:]]
        ratio = statistics.mean(first) / statistics.mean(warm)
        ratios.append(ratio)
        print(f"run {run + 1}: ready in {ready:.1f} s; latency ms "
              + " ".join(f"{latency * 1000:.0f}" for latency, _ in figures)
              + "; work ms " + " ".join(f"{work * 1000:.0f}" for _, work in figures)
              + f"; first / warm = {ratio:.2f}")
    print(f"first / warm over {args.runs} runs: median {statistics.median(ratios):.2f}, "
          f"max {max(ratios):.2f}")


if __name__ == "__main__":
    main()
