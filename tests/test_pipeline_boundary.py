"""Pipeline-level boundary behaviour: border sliding keeps strong squeezes fold-free."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import skimage.data

from retarget import pipeline
from retarget.constraints import sliding_border, stretched_boundary
from retarget.coordinates import signed_area
from retarget.energy import conformal_energy_matrix, energy
from retarget.experiments import sample_vertex_field
from retarget.importance import face_weights, importance_at, mean_importance_per_face, working_image
from retarget.mesh import regular_mesh
from retarget.solve import ConformalSolver


def pipeline_problem(name, aspect):
    """Mesh, weights and target size as retarget() builds them (hexagons, defaults)."""
    image = getattr(skimage.data, name)()
    rows, cols = image.shape[:2]
    out_w, out_h = pipeline.target_size(cols, rows, aspect=aspect)
    edge = pipeline.default_cell(cols, rows)
    side = int(max(256, np.ceil(pipeline.MAP_PIXELS_PER_CELL * max(rows, cols) / edge)))
    importance = importance_at(working_image(image, side)[0], "auto")
    grid = regular_mesh("hexagon", float(cols), float(rows), edge)
    weights = face_weights(mean_importance_per_face(grid, importance)) * grid.inside_fraction
    return grid, weights, float(out_w), float(out_h)


def folds_over_target(grid, deformed, width, height):
    z = deformed[grid.faces]
    meets = (
        (z.real.max(axis=1) > 0) & (z.real.min(axis=1) < width)
        & (z.imag.max(axis=1) > 0) & (z.imag.min(axis=1) < height)
    )
    return int(np.count_nonzero((signed_area(z) <= 0) & meets))


def border_deviation(grid, deformed, width, height, samples=1000):
    t = np.linspace(0.0, 1.0, samples)
    w, h = grid.width, grid.height
    mapped = [sample_vertex_field(grid, deformed, p) for p in
              (1j * h * t, w + 1j * h * t, w * t + 0j, w * t + 1j * h)]
    return float(np.abs(np.concatenate([mapped[0].real, mapped[1].real - width,
                                        mapped[2].imag, mapped[3].imag - height])).max())


@pytest.mark.parametrize(("name", "aspect"), [("chelsea", "9:16"), ("coffee", "9:16"),
                                              ("rocket", "9:16")])
def test_strong_squeezes_do_not_fold_over_the_target(name, aspect):
    # With vertex sliding these had 19, 17 and 11 folded faces over the target.
    grid, weights, width, height = pipeline_problem(name, aspect)
    constraints = sliding_border(grid, width, height)
    deformed, _, _, _ = pipeline._solve_without_foldovers(
        grid, "mean_value", weights, constraints, width, height
    )
    assert folds_over_target(grid, deformed, width, height) == 0
    assert border_deviation(grid, deformed, width, height) < 0.05  # measured <= 0.014 px


def test_energy_on_photo_weights_is_below_the_fixed_stretch():
    grid, weights, width, height = pipeline_problem("coffee", "4:3")
    matrix = conformal_energy_matrix(grid, "mean_value", weights)
    border = ConformalSolver(matrix, sliding_border(grid, width, height)).solve()
    fixed = ConformalSolver(matrix, stretched_boundary(grid, width, height)).solve()
    # Measured 0.80.
    assert energy(grid, "mean_value", border, weights) <= 0.9 * energy(
        grid, "mean_value", fixed, weights
    )


def test_retarget_uses_border_sliding():
    # The warp alone: a crop would move the cut sides off the output on purpose.
    result = pipeline.retarget(skimage.data.chelsea(), aspect="9:16", crop="none")
    width, height = result.image.shape[1], result.image.shape[0]
    assert folds_over_target(result.mesh, result.deformed, width, height) == 0
    assert border_deviation(result.mesh, result.deformed, width, height) < 0.05
    assert result.diagnostics["stiffening_rounds"] >= 1


def test_fold_over_rounds_probe_again_only_past_the_weight_spread(monkeypatch):
    # The rounds refactorise without the condition probe while the weights' spread over
    # the first solve's stays under REWEIGHT_PROBE_SPREAD, and with it beyond.
    grid, weights, width, height = pipeline_problem("coffee", "1:1")
    probes = []
    original = ConformalSolver.refactor

    def spy(self, matrix, *, probe=True, **options):
        probes.append(probe)
        return original(self, matrix, probe=probe, **options)

    monkeypatch.setattr(ConformalSolver, "refactor", spy)
    solve = pipeline._refactoring_solve(grid, "mean_value", sliding_border(grid, width, height))
    solve(weights)
    stiffer = weights * np.where(np.arange(weights.size) % 2, 16.0, 1.0)
    spread = weights * np.where(np.arange(weights.size) % 2,
                                 2.0 * pipeline.REWEIGHT_PROBE_SPREAD, 1.0)
    within, _ = solve(stiffer)
    solve(spread)
    assert probes == [False, True]
    fresh = ConformalSolver(conformal_energy_matrix(grid, "mean_value", stiffer),
                            sliding_border(grid, width, height)).solve()
    assert np.abs(within - fresh).max() < 1e-9 * np.abs(fresh).max()


def test_a_round_too_ill_conditioned_to_solve_ends_the_stiffening(monkeypatch):
    """A re-solve that fails (the rounds' weights spread too widely for the system to be
    solved, though the first weights solved) ends the local stiffening: the blends start
    from the last weights that solved, the call does not fail. A first solve that fails
    is the problem's own and is raised."""
    grid, weights, width, height = pipeline_problem("coffee", "9:16")
    constraints = sliding_border(grid, width, height)
    real = pipeline._refactoring_solve(grid, "mean_value", constraints)
    calls = []

    def failing_second(trial, line_matrix=None):
        calls.append(trial.copy())
        if len(calls) == 2:
            raise ValueError("the constrained system is singular (simulated)")
        return real(trial)

    deformed, final, _, rounds = pipeline._solve_without_foldovers(
        grid, "mean_value", weights, constraints, width, height, solve=failing_second)
    assert len(calls) >= 3  # the failed round, then at least one blend
    assert np.all(np.isfinite(deformed))
    # The blends are of the first weights: the failed round's were never kept.
    mean = float(np.exp(np.log(weights).mean()))
    blends = [weights ** (1 - t) * mean ** t * (grid.inside_fraction if t == 1.0 else 1)
              for t in pipeline.FOLDOVER_BLENDS]
    assert any(np.allclose(final, blend, rtol=1e-12) for blend in blends)
    assert rounds == len(calls) - 2  # re-solves that solved

    def failing_first(trial, line_matrix=None):
        raise ValueError("the constrained system is singular")

    with pytest.raises(ValueError, match="singular"):
        pipeline._solve_without_foldovers(
            grid, "mean_value", weights, constraints, width, height, solve=failing_first)


@pytest.mark.parametrize("with_lines", [False, True])
def test_rounds_that_cure_no_fold_give_way_to_the_blends(monkeypatch, with_lines):
    """Without a line term, FOLDOVER_STALL rounds in a row that leave no fewer folds than
    the fewest so far end the local stiffening (a round with fewer starts the count
    again) and the blends follow; with a line term its pass keeps every round."""
    grid, weights, width, height = pipeline_problem("coffee", "9:16")
    constraints = sliding_border(grid, width, height)
    real = pipeline._refactoring_solve(grid, "mean_value", constraints)
    line_matrix = sp.csr_matrix(np.eye(3)) if with_lines else None
    calls = []

    def solve(trial, term=None):
        calls.append((trial.copy(), term))
        return real(trial)

    # Folds per solve, whatever the solution: 3, 3, then 2 for ever, none once blending.
    counts = iter([3, 3] + [2] * 100)

    def scripted_folds(polygons, target_width, target_height):
        folded = np.zeros(polygons.shape[0], dtype=bool)
        blending = len(calls) > 1 and not np.all(calls[-1][0] >= weights * (1 - 1e-12))
        folded[:0 if blending else next(counts)] = True
        return folded

    monkeypatch.setattr(pipeline, "_relevant_folds", scripted_folds)
    _, final, _, rounds = pipeline._solve_without_foldovers(
        grid, "mean_value", weights, constraints, width, height, line_matrix, solve=solve,
        remeasure=(lambda solution: line_matrix) if with_lines else None)
    stiffened = [trial for trial, _ in calls if np.all(trial >= weights * (1 - 1e-12))]
    first_pass = [term for _, term in calls[:1 + pipeline.FOLDOVER_ROUNDS]]
    if with_lines:
        # The first solve and every round of the first pass hold the whole term.
        assert all(term is None or term is line_matrix for term in first_pass)
        assert len(stiffened) > 1 + pipeline.FOLDOVER_ROUNDS
    else:
        # The first solve (3 folds), a round with 3, one with 2 (the fewest: the count
        # starts again), FOLDOVER_STALL more with 2; then the first blend, fold-free.
        assert len(stiffened) == 3 + pipeline.FOLDOVER_STALL
        assert len(calls) == len(stiffened) + 1 and rounds == len(calls) - 1
        mean = float(np.exp(np.log(stiffened[-1]).mean()))
        blend = stiffened[-1] ** (1 - pipeline.FOLDOVER_BLENDS[0]) * mean ** (
            pipeline.FOLDOVER_BLENDS[0])
        np.testing.assert_allclose(final, blend, rtol=1e-12)


def test_a_round_stiffens_a_fold_more_than_its_neighbours():
    """One round's factors: a relevant folded face (negative area, so also about to fold)
    takes FOLDOVER_NEAR_STIFFENING; a face sharing a vertex with it takes at least
    FOLDOVER_STIFFENING (more if it is about to fold, or in the band's light half); no
    face loses weight or goes past the ceiling."""
    grid, weights, width, height = pipeline_problem("coffee", "9:16")
    constraints = sliding_border(grid, width, height)
    real = pipeline._refactoring_solve(grid, "mean_value", constraints)
    trials, solutions = [], []

    def solve(trial, line_matrix=None):
        trials.append(trial.copy())
        deformed, matrix = real(trial)
        solutions.append(deformed)
        return deformed, matrix

    pipeline._solve_without_foldovers(grid, "mean_value", weights, constraints, width, height,
                                      solve=solve)
    assert len(trials) >= 2
    faces = grid.faces
    folded = pipeline._relevant_folds(solutions[0][faces], width, height)
    factor = trials[1] / trials[0]
    ceiling = pipeline.FOLDOVER_MAX_WEIGHT * weights.max()
    free = trials[1] < ceiling * (1 - 1e-12)
    assert (folded & free).sum() >= 5
    assert np.allclose(factor[folded & free], pipeline.FOLDOVER_NEAR_STIFFENING)
    touched = np.zeros(grid.vertices.shape[0], dtype=bool)
    touched[faces[folded].ravel()] = True
    plain_area = (width / grid.width) * (height / grid.height) * signed_area(
        grid.vertices[faces])
    ratio = signed_area(solutions[0][faces]) / plain_area
    near = np.where(ratio < pipeline.FOLDOVER_NEAR_AREA, np.minimum(
        pipeline.FOLDOVER_NEAR_AREA / np.maximum(ratio, 1e-12),
        pipeline.FOLDOVER_NEAR_STIFFENING), 1.0)
    around = touched[faces].any(axis=1) & ~folded & free
    assert around.sum() >= 5
    expected = np.maximum(near[around], pipeline.FOLDOVER_STIFFENING)
    in_band = np.maximum(expected, pipeline.FOLDOVER_BAND_STIFFENING)
    assert np.all(np.isclose(factor[around], expected) | np.isclose(factor[around], in_band))
    # Not all of them are about to fold: some take the neighbours' own factor.
    assert np.isclose(factor[around], pipeline.FOLDOVER_STIFFENING).any()
    assert factor.min() >= 1.0 - 1e-12 and trials[1].max() <= max(ceiling, weights.max())


def test_the_last_step_of_a_line_term_is_kept_only_if_it_folds_nothing():
    """With a line term, after the rounds one more solve with the last weights measures
    the term on the answer of the rounds. If that solve folds a face over the target, the
    answer of the rounds stays, and the solve is made once more with the answer's own
    term (a Retargeter's solver ends where the answer is)."""
    grid, weights, width, height = pipeline_problem("coffee", "9:16")
    constraints = sliding_border(grid, width, height)
    real = pipeline._refactoring_solve(grid, "mean_value", constraints)
    centre = int(np.argmin(np.abs(grid.vertices[grid.faces].mean(axis=1)
                                  - (grid.width + 1j * grid.height) / 2)))

    def remeasure(deformed):
        return object()  # a term only the solve below reads

    def run(fold_at):
        calls, answers = [], []

        def solve(trial, term=None):
            calls.append((trial.copy(), term))
            deformed, matrix = real(trial)
            if len(calls) - 1 == fold_at:
                # Mirrored across its centre's vertical: the face turns over.
                corners = grid.faces[centre]
                deformed = deformed.copy()
                centroid = deformed[corners].mean()
                deformed[corners] = centroid - np.conj(deformed[corners] - centroid)
            answers.append(deformed)
            return deformed, matrix

        answer = pipeline._solve_without_foldovers(
            grid, "mean_value", weights, constraints, width, height, solve=solve,
            remeasure=remeasure)
        return answer, calls, answers

    (deformed, final, _, rounds), calls, answers = run(fold_at=-1)
    assert rounds >= 2 and len(calls) == rounds + 1  # the first solve, rounds, last step
    assert np.array_equal(calls[-1][0], calls[-2][0])  # the last step: the same weights
    np.testing.assert_array_equal(deformed, answers[-1])
    # The same sequence with the last step folding: the rounds' answer, solved again.
    last = len(calls) - 1
    (deformed, again, _, fewer), calls, answers = run(fold_at=last)
    assert fewer == rounds - 1 and len(calls) == last + 2
    np.testing.assert_array_equal(again, final)
    np.testing.assert_array_equal(deformed, answers[last - 1])
    assert calls[-1][1] is calls[last - 1][1]  # solved again with the answer's term


def test_lines_that_cannot_be_kept_without_folds_are_given_up_before_the_weights():
    """With a line term, folds the local rounds cannot cure make the solve relax the term,
    then give the lines up (the term times zero), stiffening again from the first weights
    each time: the answer folds nothing and its weights are rounds of the first ones, not
    a blend towards uniform."""
    grid, weights, width, height = pipeline_problem("coffee", "9:16")
    constraints = sliding_border(grid, width, height)
    real = pipeline._refactoring_solve(grid, "mean_value", constraints)
    centre = int(np.argmin(np.abs(grid.vertices[grid.faces].mean(axis=1)
                                  - (grid.width + 1j * grid.height) / 2)))
    line_matrix = sp.csr_matrix(np.eye(3))  # stands for a term: only its values are read
    calls = []

    def solve(trial, term=None):
        given_up = term is not None and not np.any(term.data)
        calls.append((trial.copy(), given_up))
        deformed, matrix = real(trial)
        if not given_up:  # the lines held straight turn a face over, whatever the weights
            corners = grid.faces[centre]
            deformed = deformed.copy()
            centroid = deformed[corners].mean()
            deformed[corners] = centroid - np.conj(deformed[corners] - centroid)
        return deformed, matrix

    deformed, final, _, rounds = pipeline._solve_without_foldovers(
        grid, "mean_value", weights, constraints, width, height, line_matrix, solve=solve,
        remeasure=lambda solution: line_matrix)
    # A first solve and the rounds with the lines, then as many with each relaxed term.
    passes = 1 + sum(scale > 0 for scale in pipeline.FOLDOVER_LINE_SCALES)
    held = passes * (1 + pipeline.FOLDOVER_ROUNDS)
    assert [given_up for _, given_up in calls] == [False] * held + [True] * (
        len(calls) - held)
    assert len(calls) > held + 1  # coffee at 9:16 takes rounds of its own
    for first in range(0, held + 1, 1 + pipeline.FOLDOVER_ROUNDS):  # from the first weights
        np.testing.assert_array_equal(calls[first][0], weights)
    assert not pipeline._relevant_folds(deformed[grid.faces], width, height).any()
    ceiling = pipeline.FOLDOVER_MAX_WEIGHT * weights.max()
    assert np.all(final >= weights * (1 - 1e-12)) and final.max() <= ceiling * (1 + 1e-12)
    assert rounds == len(calls) - 1
