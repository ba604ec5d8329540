"""OpenAPI-driven test: schemathesis (v4) against the live server, with every check.

Every operation of ``/openapi.json`` is called with generated requests, valid and
invalid, in all of schemathesis's phases (examples, coverage, fuzzing, stateful); each
response must be documented (status, media type, headers, body schema), no response may
be a 5xx, invalid requests must be refused.

The run is schemathesis's own runner (``python -m schemathesis.cli run``), not its pytest
plugin: the plugin (``schemathesis.pytest.from_fixture``) fails on pytest 9, which no
longer has ``Node._nodeid``.

One check is adjusted, with the reason: ``positive_data_acceptance`` expects 2xx for
any request that matches the schema, but JSON Schema cannot say "these bytes are a
decodable image of at least 2 x 2 pixels" or "this size is within 8x of the uploaded
image's", so a valid-looking request may rightly get 415 (not an image) or 422 (corrupt,
too small or too large, beyond the library's limits). Those two statuses are added to its
expected ones (and 5xx removed); every other check is as schemathesis ships it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from conftest import LiveServer

pytest.importorskip("schemathesis", reason="schemathesis is not installed")

pytestmark = pytest.mark.slow

CONFIG = """\
[checks.positive_data_acceptance]
expected-statuses = ["2xx", "3xx", "401", "403", "404", "409", "415", "422", "429"]
"""

#: Examples per operation and phase; the whole run takes ~10 s.
MAX_EXAMPLES = 15


def test_openapi_conformance(live_server: LiveServer, tmp_path: Path) -> None:
    config = tmp_path / "schemathesis.toml"
    config.write_text(CONFIG)
    command = [
        sys.executable, "-m", "schemathesis.cli", "--config-file", str(config), "--no-color",
        "run", live_server.url + "/openapi.json", "--checks", "all",
        "--max-examples", str(MAX_EXAMPLES), "--generation-deterministic",
        "--request-timeout", "30", "--warnings", "off",
    ]
    run = subprocess.run(command, capture_output=True, text=True, timeout=120,
                         cwd=tmp_path)
    output = run.stdout + run.stderr
    assert run.returncode == 0, output
    assert "6 selected / 6 total" in output, output  # every operation was tested
    assert "passed" in output and "failed" not in output.lower(), output
