"""Shared fixtures of the tests: test images and live uvicorn servers.

A live server is a real ``uvicorn`` (or ``retarget serve``) process on 127.0.0.1 and a
free port, configured through ``RETARGET_*`` environment variables, waited for on
``/readyz`` and stopped (SIGTERM, then SIGKILL of its process group) at the end of the
session. Its log goes to a temporary file, shown when it fails to start.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import socket
import struct
import subprocess
import sys
import time
import types
import urllib.error
import urllib.request
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------------------ images


def small(image: np.ndarray, side: int) -> np.ndarray:
    """``image`` resized (area interpolation) so its longer side is ``side`` pixels."""
    import cv2

    rows, cols = image.shape[:2]
    scale = side / max(rows, cols)
    size = (max(2, round(cols * scale)), max(2, round(rows * scale)))
    return np.ascontiguousarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA))


@pytest.fixture(scope="session")
def astronaut() -> np.ndarray:
    """skimage's astronaut, 512 x 512 RGB."""
    from skimage import data

    return np.ascontiguousarray(data.astronaut())


@pytest.fixture(scope="session")
def chelsea() -> np.ndarray:
    """skimage's chelsea (a cat), 451 x 300 RGB."""
    from skimage import data

    return np.ascontiguousarray(data.chelsea())


@pytest.fixture(scope="session")
def small_png(astronaut: np.ndarray) -> bytes:
    """A 128 x 128 PNG: quick to retarget."""
    import cv2

    from retarget.imageio import encode_image

    return encode_image(cv2.resize(astronaut, (128, 128), interpolation=cv2.INTER_AREA), "png")


@pytest.fixture(scope="session")
def bomb_png() -> bytes:
    """A 100-byte PNG whose header declares 100,000 x 100,000 pixels."""
    def chunk(kind: bytes, payload: bytes) -> bytes:
        crc = zlib.crc32(kind + payload) & 0xFFFFFFFF
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
            + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))


@pytest.fixture(scope="session")
def gif_bytes() -> bytes:
    """A small, valid GIF (a format the service does not take)."""
    from PIL import Image

    out = io.BytesIO()
    Image.new("RGB", (8, 8), (200, 10, 10)).save(out, format="GIF")
    assert out.getvalue().startswith(b"GIF8")
    return out.getvalue()


# ------------------------------------------------------------------------ live servers


@dataclass
class LiveServer:
    """A running service process."""

    url: str
    process: subprocess.Popen[bytes]
    log: Path
    env: dict[str, str]

    def request(self, method: str, path: str, *, body: bytes | None = None,
                headers: dict[str, str] | None = None, timeout: float = 60.0
                ) -> tuple[int, dict[str, str], bytes]:
        """One HTTP request with urllib; (status, headers, body), errors included."""
        req = urllib.request.Request(self.url + path, data=body, method=method,
                                     headers=headers or {})
        try:
            with urllib.request.urlopen(req, timeout=timeout) as answer:
                return answer.status, dict(answer.headers.items()), answer.read()
        except urllib.error.HTTPError as error:
            with error:
                return error.code, dict(error.headers.items()), error.read()

    def metrics(self) -> str:
        """The /metrics text."""
        return self.request("GET", "/metrics")[2].decode()


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start_server(log_dir: Path, name: str, env: dict[str, str], *, cli: bool = False,
                 ready_timeout: float = 90.0) -> LiveServer:
    """Start a service process and wait until ``/readyz`` answers 200."""
    port = free_port()
    environment = {k: v for k, v in os.environ.items() if not k.startswith("RETARGET_")}
    environment.update(env)
    environment["PYTHONUNBUFFERED"] = "1"
    if cli:
        command = [sys.executable, "-m", "retarget.cli", "serve", "--host", "127.0.0.1",
                   "--port", str(port)]
    else:
        command = [sys.executable, "-m", "uvicorn", "service.app:app", "--host", "127.0.0.1",
                   "--port", str(port), "--log-level", "warning"]
    log = log_dir / f"{name}.log"
    with log.open("wb") as out:
        process = subprocess.Popen(command, cwd=ROOT, env=environment, stdout=out,
                                   stderr=subprocess.STDOUT, start_new_session=True)
    server = LiveServer(f"http://127.0.0.1:{port}", process, log, dict(env))
    deadline = time.monotonic() + ready_timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            pytest.fail(f"server {name} exited with {process.returncode}:\n{log.read_text()}")
        with contextlib.suppress(OSError):
            status, _, _ = server.request("GET", "/readyz", timeout=2.0)
            if status == 200:
                return server
        time.sleep(0.1)
    stop_server(server)
    pytest.fail(f"server {name} not ready within {ready_timeout} s:\n{log.read_text()}")


def stop_server(server: LiveServer) -> None:
    """SIGTERM (graceful: uvicorn shuts the pool down), then kill the process group."""
    process = server.process
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            pass
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGKILL)  # the group this fixture started
    with contextlib.suppress(subprocess.TimeoutExpired):
        process.wait(timeout=5)


@pytest.fixture(scope="session")
def server_logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Directory of the live servers' logs."""
    return tmp_path_factory.mktemp("service-logs")


@pytest.fixture(scope="session")
def live_server(server_logs: Path) -> Iterator[LiveServer]:
    """The service with its defaults (process pool), started by ``retarget serve``."""
    server = start_server(server_logs, "default", {"RETARGET_WORKERS": "2",
                                                   "RETARGET_QUEUE_SIZE": "8"}, cli=True)
    yield server
    stop_server(server)


@pytest.fixture(scope="session")
def tight_server(server_logs: Path) -> Iterator[LiveServer]:
    """One worker process, a queue of one, a 1 MiB body limit (uvicorn started directly)."""
    server = start_server(server_logs, "tight", {
        "RETARGET_WORKERS": "1", "RETARGET_QUEUE_SIZE": "1", "RETARGET_RETRY_AFTER": "2",
        "RETARGET_MAX_BODY_BYTES": str(1024 * 1024),
    })
    yield server
    stop_server(server)


@pytest.fixture(scope="session")
def timeout_server(server_logs: Path) -> Iterator[LiveServer]:
    """A thread pool and a request time limit far below any job's duration."""
    server = start_server(server_logs, "timeout", {
        "RETARGET_WORKERS": "1", "RETARGET_POOL": "thread", "RETARGET_REQUEST_TIMEOUT": "0.02",
    })
    yield server
    stop_server(server)


def cli_usage_error(argv: list[str], capsys) -> str:
    """Run the command line in process on ``argv``, which must be refused as a usage error
    (exit 2); its standard error."""
    import pytest

    from retarget.cli import main

    with pytest.raises(SystemExit) as excinfo:
        main(argv)
    assert excinfo.value.code == 2
    return capsys.readouterr().err


def bench_module(name: str) -> types.ModuleType:
    """A script of ``bench/`` imported as a module: its scenes and measures serve tests too
    (``bench/objects.py``)."""
    import importlib.util

    path = ROOT / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    # The scripts import each other by name (as when run from bench/): bench/ is on the
    # path while one loads, and only then, or its service.py would shadow the service
    # package in the worker processes the service tests spawn (they inherit sys.path).
    folder = str(ROOT / "bench")
    sys.path.insert(0, folder)
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(folder)
    return module
