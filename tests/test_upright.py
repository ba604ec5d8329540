"""The turning term (``upright``): its matrix as theorems, the pipeline's use of it, and the
switch at each edge (library ValueError, CLI exit 2, service 422, live HTTP)."""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import httpx
import numpy as np
import pytest
from skimage import data
from test_service import post, running_client

from retarget import pipeline
from retarget.cli.options import RetargetOptions, add_retarget_arguments
from retarget.energy import face_rotations, rotation_energy_matrix
from retarget.imageio import encode_image, write_image
from retarget.mesh import MESH_KINDS, regular_mesh

if TYPE_CHECKING:
    from conftest import LiveServer


def quadratic(matrix, deformed: np.ndarray) -> float:
    x = np.concatenate([deformed.real, deformed.imag])
    return float(x @ (matrix @ x))


@pytest.fixture(scope="module", params=MESH_KINDS)
def mesh(request):
    return regular_mesh(request.param, 90.0, 64.0, 8.0)


@pytest.fixture(scope="module")
def weights(mesh):
    return np.random.default_rng(1).uniform(0.0, 3.0, mesh.faces.shape[0])


# ------------------------------------------------------------------- the matrix


def test_matrix_is_exactly_symmetric_and_positive_semi_definite(mesh, weights):
    matrix = rotation_energy_matrix(mesh, weights)
    assert matrix.shape == (2 * mesh.vertices.shape[0],) * 2
    assert abs(matrix - matrix.T).max() == 0
    eigenvalues = np.linalg.eigvalsh(matrix.toarray())
    assert eigenvalues.min() >= -1e-12 * eigenvalues.max()


def test_rank_is_the_number_of_weighted_faces(mesh, weights):
    """One rank-one term per face (the turn of its affine fit), independent of the
    others: the null space is everything that turns no weighted face."""
    some = weights.copy()
    some[::3] = 0.0
    eigenvalues = np.linalg.eigvalsh(rotation_energy_matrix(mesh, some).toarray())
    assert int(np.sum(eigenvalues > 1e-9 * eigenvalues.max())) == int(np.sum(some > 0))


def test_translations_scalings_and_the_plain_stretch_cost_nothing(mesh, weights):
    matrix = rotation_energy_matrix(mesh, weights)
    z = mesh.vertices
    scale = quadratic(matrix, np.exp(0.4j) * z)  # a turned copy, for the scale
    for deformed in (z + (3 - 2j), 2.5 * z + 1j, 1.7 * z.real + 0.6j * z.imag,
                     0.3 * z.real + 2.0j * z.imag - 5):
        assert abs(quadratic(matrix, deformed)) <= 1e-12 * scale


def test_a_turn_costs_the_weighted_area_times_the_sine_squared(mesh, weights):
    matrix = rotation_energy_matrix(mesh, weights)
    for angle, scale in ((0.3, 1.5), (-1.1, 0.7), (np.pi / 2, 1.0)):
        turned = scale * np.exp(1j * angle) * mesh.vertices + (4 + 1j)
        expected = np.sum(weights * mesh.face_area) * (scale * np.sin(angle)) ** 2
        assert quadratic(matrix, turned) == pytest.approx(expected, rel=1e-9)
        assert np.allclose(face_rotations(mesh, turned), angle, atol=1e-12)


def test_the_stored_pattern_does_not_depend_on_the_weights(mesh, weights):
    """The solver refactorises numerically only when the pattern stays: zeros are kept."""
    matrix = rotation_energy_matrix(mesh, weights)
    zero = rotation_energy_matrix(mesh, np.zeros_like(weights))
    assert zero.nnz == matrix.nnz and not np.any(zero.data)
    assert np.array_equal(zero.indices, matrix.indices)
    assert np.array_equal(zero.indptr, matrix.indptr)


def test_face_rotations_reads_no_turn_in_a_stretch(mesh):
    stretched = 1.9 * mesh.vertices.real + 0.4j * mesh.vertices.imag
    assert np.abs(face_rotations(mesh, stretched)).max() <= 1e-12


@pytest.mark.parametrize("bad", [np.array([-1.0]), np.array([np.nan]), "heavy"])
def test_bad_weights_raise_naming_them(mesh, bad):
    values = np.ones(mesh.faces.shape[0]) if isinstance(bad, str) else np.resize(
        np.r_[np.ones(mesh.faces.shape[0] - 1), bad], mesh.faces.shape[0])
    with pytest.raises(ValueError, match="weights"):
        rotation_energy_matrix(mesh, bad if isinstance(bad, str) else values)
    with pytest.raises(ValueError, match="weights"):
        rotation_energy_matrix(mesh, np.ones(3))


# ----------------------------------------------------------------- the pipeline


def run(image, **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pipeline.retarget(image, **options)


def important_turn(result) -> float:
    """95th percentile of the turn of the important faces, degrees."""
    turned = np.degrees(np.abs(face_rotations(result.mesh, result.deformed)))
    return float(np.percentile(turned[result.face_importance > 0.5], 95))


@pytest.fixture(scope="module")
def rocket():
    return cv2.resize(data.rocket(), (320, 213), interpolation=cv2.INTER_AREA)


def test_the_rocket_stands_upright(rocket):
    """4:3 -> 9:16, the warp alone: the conformal energy leans the rocket and its gantry
    (their faces turned by 11.6 degrees, 95th percentile); the term halves it."""
    leaning = run(rocket, aspect="9:16", crop="none", upright=0)
    upright = run(rocket, aspect="9:16", crop="none")
    assert upright.diagnostics["upright"] == pipeline.DEFAULT_UPRIGHT
    assert important_turn(leaning) > 8.0
    assert important_turn(upright) < 0.6 * important_turn(leaning)
    assert upright.diagnostics["flipped_faces"] == 0


def test_a_uniform_importance_solves_as_without_the_term():
    """No face weighs above the floor: the term is zero, whatever its weight."""
    image = data.coffee()[::2, ::2]
    plain = run(image, size=(200, 100), importance="none", crop="none", upright=0)
    turned = run(image, size=(200, 100), importance="none", crop="none", upright=50)
    assert np.abs(turned.deformed - plain.deformed).max() <= 1e-9 * 300


def test_a_similar_target_is_still_the_plain_resize():
    """Halving both sides: the scaling turns nothing and has no conformal energy, so it
    stays the minimiser with the term."""
    image = data.coffee()[::2, ::2]
    result = run(image, size=(150, 100), crop="none", upright=50)
    assert np.abs(result.deformed - 0.5 * result.mesh.vertices).max() <= 1e-6 * 300


def test_the_fixed_border_solves_without_the_term(rocket):
    fixed = run(rocket, aspect="1:1", crop="none", boundary="fixed")
    alone = run(rocket, aspect="1:1", crop="none", boundary="fixed", upright=0)
    assert fixed.diagnostics["upright"] == 0.0
    assert np.array_equal(fixed.deformed, alone.deformed)


def test_the_identity_reports_the_weight():
    image = data.camera()[::8, ::8]
    same = run(image, size=(image.shape[1], image.shape[0]), upright=1.5)
    assert same.diagnostics["shortcut"] == "identity" and same.diagnostics["upright"] == 1.5


def test_handles_and_crop_candidates_take_the_term(rocket):
    """The term is part of every solve: with handles (their rows with the border's), and
    in the crop candidates (the winner's diagnostics say so)."""
    rows = rocket.shape[0]
    handle = [((160, 100), (106, 100))]
    held = run(rocket, aspect="1:1", points=handle, upright=2)
    free = run(rocket, aspect="1:1", points=handle, upright=0)
    assert held.diagnostics["upright"] == 2 and held.image.shape[:2] == (rows, rows)
    assert np.abs(held.deformed - free.deformed).max() > 0.1  # the term is in the solve
    cropped = run(rocket, aspect="9:16", crop="auto", upright=3)
    assert cropped.diagnostics["crop"] > 0 and cropped.diagnostics["upright"] == 3


@pytest.mark.parametrize("bad", [-0.1, np.inf, np.nan, 1e5, True, "2", None])
def test_bad_upright_raises_naming_it(bad):
    with pytest.raises(ValueError, match="upright"):
        pipeline.retarget(data.camera()[::8, ::8], aspect="1:1", upright=bad)


def test_the_editor_replays_a_fresh_call_with_the_term(rocket):
    """Retargeter: an update at a new size solves as a fresh call with the term does."""
    from retarget.interactive import Retargeter

    editor = Retargeter(rocket, aspect="1:1", upright=2)
    update = editor.update(aspect="9:16")
    fresh = run(rocket, aspect="9:16", crop="none", upright=2)
    assert np.abs(update.deformed - fresh.deformed).max() <= 1e-6 * 320
    assert update.diagnostics["stiffening_rounds"] == fresh.diagnostics["stiffening_rounds"]


# --------------------------------------------------------------- at each edge


def test_cli_carries_upright_to_the_library_and_the_service():
    parser = argparse.ArgumentParser()
    add_retarget_arguments(parser)
    options = RetargetOptions.from_args(parser.parse_args(["--aspect", "1:1",
                                                           "--upright", "0"]))
    assert options.pipeline_kwargs()["upright"] == 0.0
    assert float(options.form_fields("png")["upright"]) == 0.0
    default = RetargetOptions.from_args(parser.parse_args(["--aspect", "1:1"]))
    assert default.pipeline_kwargs()["upright"] == pipeline.DEFAULT_UPRIGHT


@pytest.mark.parametrize("bad", ["-1", "nan", "inf", "strong", "1e5"])
def test_cli_refuses_a_bad_upright_with_exit_2(tmp_path: Path, bad: str, capsys) -> None:
    from conftest import cli_usage_error

    source = tmp_path / "in.png"
    write_image(source, data.camera()[::8, ::8])
    assert "upright" in cli_usage_error(
        [str(source), "-o", str(tmp_path / "out.png"), "--aspect", "1:1", "--upright", bad],
        capsys)


@pytest.fixture(scope="module")
def client() -> Any:
    with running_client() as test:
        yield test


@pytest.mark.parametrize("bad", ["-1", "nan", "inf", "upright", "20000"])
def test_service_refuses_a_bad_upright_with_422(client: Any, bad: str) -> None:
    answer = post(client, encode_image(data.camera()[::8, ::8], "png"),
                  {"aspect": "1:1", "upright": bad}, headers={"Accept": "application/json"})
    assert answer.status_code == 422
    assert answer.headers["content-type"].startswith("application/problem+json")
    assert "upright" in answer.json()["detail"]


def test_live_server_takes_the_upright_field(live_server: LiveServer, rocket) -> None:
    files = {"image": ("rocket.png", encode_image(rocket, "png"), "image/png")}
    with httpx.Client(timeout=60) as http:
        for value in ("0", "3.5"):
            answer = http.post(live_server.url + "/retarget", files=files,
                               data={"aspect": "1:1", "upright": value, "crop": "none"},
                               headers={"Accept": "application/json"})
            assert answer.status_code == 200, answer.text
            assert answer.json()["diagnostics"]["upright"] == float(value)
