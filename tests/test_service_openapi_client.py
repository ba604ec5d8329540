"""A Python client generated from the live server's ``/openapi.json`` works against it.

``openapi-python-client`` (a dev dependency) generates a package from the document the
server serves; the test imports it, retargets a photo through it, reads the JSON answer
through its models, and checks a problem answer, the importance map and readiness.
Generation must give no warning: a warning means a piece of the API the client lacks.
"""

from __future__ import annotations

import base64
import importlib
import io
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import httpx2
import numpy as np
import pytest

from retarget.imageio import decode_image, encode_image
from retarget.pipeline import target_size

if TYPE_CHECKING:
    from conftest import LiveServer

pytestmark = pytest.mark.slow

# the generated code's HTTP client (installed with openapi-python-client), not httpx2
httpx = pytest.importorskip("httpx", reason="httpx comes with openapi-python-client (dev)")

PACKAGE = "retarget_generated_client"

#: The generator reads only application/octet-stream as bytes; the service's images are
#: bytes too (its own documented option for other binary types).
CONFIG = """\
package_name_override: retarget_generated_client
post_hooks: []
content_type_overrides:
  image/png: application/octet-stream
  image/jpeg: application/octet-stream
  image/webp: application/octet-stream
"""


@pytest.fixture(scope="module")
def client_package(live_server: LiveServer, tmp_path_factory: pytest.TempPathFactory
                   ) -> Iterator[ModuleType]:
    generator = shutil.which("openapi-python-client",
                             path=str(Path(sys.executable).parent)) or shutil.which(
        "openapi-python-client")
    if generator is None:
        pytest.skip("openapi-python-client is not installed (pip install -e '.[dev]')")
    directory = tmp_path_factory.mktemp("generated-client")
    document = directory / "openapi.json"
    document.write_bytes(httpx2.get(live_server.url + "/openapi.json").content)
    config = directory / "config.yaml"
    config.write_text(CONFIG)
    done = subprocess.run(
        [generator, "generate", "--path", str(document), "--meta", "none", "--config",
         str(config), "--output-path", str(directory / PACKAGE), "--fail-on-warning"],
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    sys.path.insert(0, str(directory))
    try:
        yield importlib.import_module(PACKAGE)
    finally:
        sys.path.remove(str(directory))
        for name in [name for name in sys.modules if name.split(".")[0] == PACKAGE]:
            del sys.modules[name]


def test_generated_client_retargets_and_reads_the_json(client_package: ModuleType,
                                                       live_server: LiveServer,
                                                       chelsea: np.ndarray) -> None:
    api = importlib.import_module(f"{PACKAGE}.api.retarget.retarget_image")
    models = importlib.import_module(f"{PACKAGE}.models")
    types = importlib.import_module(f"{PACKAGE}.types")
    png = encode_image(chelsea, "png")
    # the JSON variant is chosen by Accept, which OpenAPI leaves out of the parameters
    client = client_package.Client(base_url=live_server.url,
                                   headers={"Accept": "application/json"},
                                   timeout=httpx.Timeout(60.0), raise_on_unexpected_status=True)
    body = models.BodyRetargetImage(
        image=types.File(payload=io.BytesIO(png), file_name="chelsea.png",
                         mime_type="image/png"),
        aspect="1:1", mesh=models.MeshKind.SQUARE, format_=models.OutputFormat.WEBP,
        quality=80)
    response = api.sync_detailed(client=client, body=body)
    assert response.status_code == 200, response.content[:500]
    answer = response.parsed
    assert isinstance(answer, models.RetargetJSON), (type(answer), response.headers)
    assert (answer.width, answer.height) == target_size(451, 300, aspect="1:1")
    assert answer.format_ == models.OutputFormat.WEBP and answer.media_type == "image/webp"
    image = decode_image(base64.b64decode(answer.image_base64))
    assert image.format == "webp" and image.image.shape == (answer.height, answer.width, 3)
    assert isinstance(answer.mesh, models.MeshJSON) and answer.mesh.kind == models.MeshKind.SQUARE
    assert len(answer.mesh.vertices) == len(answer.mesh.deformed) > 4
    assert all(len(point) == 2 for point in answer.mesh.deformed)
    assert answer.timings["render"] > 0
    assert response.headers["x-retarget-width"] == str(answer.width)

    # a problem answer arrives as the client's Problem model
    refused = api.sync_detailed(client=client, body=models.BodyRetargetImage(
        image=types.File(payload=io.BytesIO(b"not an image"), file_name="x.txt"),
        aspect="1:1"))
    assert refused.status_code == 415
    assert isinstance(refused.parsed, models.Problem)
    assert refused.parsed.type_.endswith("/unsupported-media-type")


def test_generated_client_importance_and_readiness(client_package: ModuleType,
                                                   live_server: LiveServer,
                                                   chelsea: np.ndarray) -> None:
    importance = importlib.import_module(f"{PACKAGE}.api.retarget.importance_image")
    readyz = importlib.import_module(f"{PACKAGE}.api.operations.readyz")
    models = importlib.import_module(f"{PACKAGE}.models")
    types = importlib.import_module(f"{PACKAGE}.types")
    client = client_package.Client(base_url=live_server.url, timeout=httpx.Timeout(60.0))
    gray = importance.sync(client=client, body=models.BodyImportanceImage(
        image=types.File(payload=io.BytesIO(encode_image(chelsea, "jpeg")),
                         file_name="chelsea.jpg"), importance="contrast:0.7,edges:0.3"))
    assert isinstance(gray, types.File)
    decoded = decode_image(gray.payload.read())
    assert decoded.image.shape == chelsea.shape[:2] and decoded.image.dtype == np.uint8
    ready = readyz.sync(client=client)
    assert isinstance(ready, models.Health) and ready.status == "ready" and ready.workers == 2
