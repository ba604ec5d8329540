"""Recovery from a worker process killed (SIGKILL) during a burst, on a live server.

Starts ``uvicorn service.app:app`` with 2 worker processes on 127.0.0.1, then per run:
a burst of 3 identical requests without a kill, as the baseline, and the same burst in
which one busy worker is killed 0.3 s after all three are in flight. The jobs are long:
by default a 256 x 256 photo with a small cell; ``--side 3464 --cell 0`` is a 12 MP photo
at the default cell. Prints every request's status and latency, the burst's wall time
against the baseline's, and the time the replacement worker took to start and warm up
(from the server's log).

    .venv/bin/python bench/worker_loss.py [--runs 3] [--side 256] [--cell 3]
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

from warmup import body_for  # the same multipart body

ROOT = Path(__file__).resolve().parent.parent


def children(pid: int) -> list[int]:
    """Worker processes of the server (spawned multiprocessing children)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid and b"spawn_main" in cmdline:
                found.append(int(entry.name))
    return found


def cpu_ticks(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])


def in_flight(url: str) -> float:
    text = urllib.request.urlopen(url + "/metrics", timeout=10).read().decode()
    return float(re.search(r"^retarget_jobs_in_flight (\S+)$", text, re.M).group(1))


def post(url: str, body: bytes, out: list[tuple[int, float]]) -> None:
    request = urllib.request.Request(url + "/retarget", data=body, headers={
        "Content-Type": "multipart/form-data; boundary=bench-boundary-77a1"})
    tic = time.monotonic()
    try:
        with urllib.request.urlopen(request, timeout=120) as answer:
            answer.read()
            status = answer.status
    except urllib.error.HTTPError as error:
        status = error.code
    out.append((status, time.monotonic() - tic))


def burst(url: str, body: bytes, server_pid: int, kill: bool) -> tuple[list, float, float]:
    """(answers, wall seconds, seconds from the start to the kill)."""
    answers: list[tuple[int, float]] = []
    threads = [threading.Thread(target=post, args=(url, body, answers)) for _ in range(3)]
    tic = time.monotonic()
    for thread in threads:
        thread.start()
    killed_at = float("nan")
    if kill:
        while in_flight(url) < 3:
            time.sleep(0.01)
        workers = children(server_pid)
        before = {pid: cpu_ticks(pid) for pid in workers}
        time.sleep(0.3)
        busy = [pid for pid in workers if cpu_ticks(pid) > before[pid]]
        os.kill(busy[0], signal.SIGKILL)
        killed_at = time.monotonic() - tic
    for thread in threads:
        thread.join()
    return answers, time.monotonic() - tic, killed_at


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--side", type=int, default=256)
    parser.add_argument("--cell", type=float, default=3, help="0: the library's default")
    args = parser.parse_args()

    import cv2
    from skimage import data

    from retarget.imageio import encode_image

    photo = cv2.resize(data.astronaut(), (args.side, args.side), interpolation=cv2.INTER_AREA)
    fields = {"aspect": "16:9", **({"cell": f"{args.cell:g}"} if args.cell > 0 else {})}
    body = body_for(encode_image(photo, "jpeg", quality=90), fields)
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    url = f"http://127.0.0.1:{port}"
    log = Path(tempfile.mkdtemp()) / "server.log"
    env = {**os.environ, "RETARGET_WORKERS": "2", "RETARGET_QUEUE_SIZE": "4"}
    with log.open("wb") as out:
        server = subprocess.Popen([sys.executable, "-m", "uvicorn", "service.app:app",
                                   "--port", str(port), "--log-level", "warning"],
                                  cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                if urllib.request.urlopen(url + "/readyz", timeout=2).status == 200:
                    break
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise SystemExit("the service did not get ready")
            time.sleep(0.1)
        print(f"{args.side} x {args.side} JPEG to 16:9, cell {args.cell:g}, 2 workers, "
              "bursts of 3")
        ratios = []
        for run in range(args.runs):
            base, base_wall, _ = burst(url, body, server.pid, kill=False)
            lost, lost_wall, killed_at = burst(url, body, server.pid, kill=True)
            ratios.append(lost_wall / base_wall)
            while len(children(server.pid)) != 2 or log.read_text().count(
                    "replaced, warm in") <= run:
                time.sleep(0.1)
            warm = re.findall(r"replaced, warm in ([0-9.]+) s", log.read_text())[-1]
            print(f"run {run + 1}: baseline {sorted(s for s, _ in base)} "
                  f"{' '.join(f'{t:.2f}' for _, t in sorted(base, key=lambda a: a[1]))} s, "
                  f"wall {base_wall:.2f} s | killed at {killed_at:.2f} s: "
                  f"{sorted(s for s, _ in lost)} "
                  f"{' '.join(f'{t:.2f}' for _, t in sorted(lost, key=lambda a: a[1]))} s, "
                  f"wall {lost_wall:.2f} s ({lost_wall / base_wall:.2f}x); "
                  f"replacement warm in {warm} s")
        print(f"burst with a kill / without, over {args.runs} runs: median "
              f"{statistics.median(ratios):.2f}x")
    finally:
        server.terminate()
        server.wait(timeout=30)


if __name__ == "__main__":
    main()
