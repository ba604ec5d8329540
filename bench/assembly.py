"""One fold-over round's assembly and solve: the cached index maps against the code before.

    python bench/assembly.py [--runs 7] [--base 7dc52bd2]

For the 1 MP photo cases of ``bench/pipeline.py`` (4:3 -> 1:1, 16:9 -> 1:1, 1:1 -> 16:9,
4:3 -> 9:16 on its three photos, hexagon mesh, sliding border), the system of
:func:`retarget.pipeline._solve_without_foldovers` is captured from a real
:func:`~retarget.pipeline.retarget` call (``crop="none"``), and a round's pieces are
timed on it for new weights (the weights the whole solve ends with):

* ``energy``: :func:`~retarget.energy.conformal_energy_matrix`;
* ``blocks``: the real form of the matrix and the blocks of the free unknowns (before:
  ``_real_form`` and ``_EliminatedKKT._split``; now: ``_QuadraticBlocks.split``);
* ``refactor``: :meth:`~retarget.solve.ConformalSolver.refactor` with ``probe=False``, as
  the rounds run it (it includes ``blocks`` and the numeric LDL^T);
* ``solve``: :meth:`~retarget.solve.ConformalSolver.solve` (refinement and checks);
* ``round``: energy + refactor + solve;
* ``whole``: the whole ``_solve_without_foldovers`` (first factorisation and every round).

"Before" is the library at the git revision ``--base`` (default: the commit before the
index maps), its ``energy``, ``solve`` and ``pipeline`` modules compiled from ``git show``
into modules of their own (the other modules are shared: they did not change), so both
run in one process. Old and new calls alternate, call by call (who goes first flips each
time: the machine's speed drifts); printed are medians over every call, then over photos,
in ms, and new / old. The largest differences of the matrices and solutions are printed
too.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
import types
import warnings
from pathlib import Path

import numpy as np
from pipeline import CASES, PHOTOS, photo, source_size

import retarget.energy
import retarget.pipeline
import retarget.solve

#: The last commit before the cached index maps of the energy and the solver.
BASE = "7dc52bd213bf775d22d7ff8c3eafbd04f5bbda19"
PIECES = ("energy", "blocks", "refactor", "solve", "round", "whole")
#: Calls of each of a round's pieces per run (the whole solve: one).
REPEATS = 5


def base_modules(revision: str) -> dict[str, types.ModuleType]:
    """``energy``, ``solve`` and ``pipeline`` at ``revision``, bound to each other."""
    root = Path(__file__).resolve().parent.parent
    modules: dict[str, types.ModuleType] = {}
    for name in ("energy", "solve", "pipeline"):
        path = f"retarget/{name}.py"
        source = subprocess.run(["git", "-C", str(root), "show", f"{revision}:{path}"],
                                capture_output=True, text=True, check=True).stdout
        module = types.ModuleType(f"base_{name}")
        module.__file__ = str(root / path)
        sys.modules[module.__name__] = module  # where dataclasses look their module up
        exec(compile(source, module.__file__, "exec"), module.__dict__)
        # What the module imported from the modules loaded before it: their base version.
        for attribute, value in list(module.__dict__.items()):
            owner = getattr(value, "__module__", None)
            if owner is not None and owner.startswith("retarget."):
                base = modules.get(owner.removeprefix("retarget."))
                if base is not None and hasattr(base, attribute):
                    setattr(module, attribute, getattr(base, attribute))
        modules[name] = module
    return modules


def captured_system(name: str, ratio: tuple[int, int], aspect: str) -> tuple:
    """The arguments of the pipeline's ``_solve_without_foldovers`` for this photo."""
    width, height = source_size(1.0e6, ratio)
    image = photo(name, width, height)
    captured = []
    solve_without_foldovers = retarget.pipeline._solve_without_foldovers

    def capture(*args, **kwargs):
        # Up to line_matrix: the pipeline's own solve function (which may start from the
        # line term's solver) is not a part of the system, each variant makes its own.
        captured.append(args[:7])
        return solve_without_foldovers(*args, **kwargs)

    retarget.pipeline._solve_without_foldovers = capture
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            retarget.pipeline.retarget(image, aspect=aspect, crop="none")
    finally:
        retarget.pipeline._solve_without_foldovers = solve_without_foldovers
    return captured[0]


class Variant:
    """One implementation's pieces on one system: a solver factorised for the first
    weights, timed for ``final`` ones."""

    def __init__(self, energy, solve, pipeline, system: tuple, final: np.ndarray):
        self.modules, self.system, self.final = (energy, solve, pipeline), system, final
        grid, coordinates, weights, constraints, *_rest, line_matrix = system
        first = energy.conformal_energy_matrix(grid, coordinates, weights)
        self.solver = solve.ConformalSolver(first, constraints, extra=line_matrix)
        self.matrix = energy.conformal_energy_matrix(grid, coordinates, self.final)
        self.solver.refactor(self.matrix, probe=False)

    def energy(self):
        grid, coordinates = self.system[:2]
        return self.modules[0].conformal_energy_matrix(grid, coordinates, self.final)

    def blocks(self):
        solver = self.solver
        if hasattr(solver, "_blocks"):
            return solver._blocks.split(self.matrix)
        solver._core._split(self.modules[1]._real_form(self.matrix, solver._extra))
        return solver._core.q_ff, solver._core.q_fa

    def refactor(self):
        self.solver.refactor(self.matrix, probe=False)

    def solve(self):
        return self.solver.solve()

    def whole(self):
        return self.modules[2]._solve_without_foldovers(*self.system)[0]


def seconds(function) -> float:
    tic = time.perf_counter()
    function()
    return time.perf_counter() - tic


def timed_pairs(old: Variant, new: Variant, runs: int) -> dict[str, dict[str, list[float]]]:
    """Seconds of every call of every piece, old and new calls alternating (who goes
    first flips each time): ``{"old" | "new": {piece: [seconds, ...]}}``."""
    times: dict[str, dict[str, list[float]]] = {"old": {}, "new": {}}
    calls = 0
    for _ in range(runs):
        for piece in PIECES:
            if piece == "round":
                continue
            for _ in range(1 if piece == "whole" else REPEATS):
                pair = (("old", old), ("new", new)) if calls % 2 == 0 else (
                    ("new", new), ("old", old))
                calls += 1
                for label, variant in pair:
                    times[label].setdefault(piece, []).append(
                        seconds(getattr(variant, piece)))
    return times


def differences(old: Variant, new: Variant) -> tuple[float, float]:
    """Largest relative differences of the energy matrices and of the whole solves'
    solutions (which see the matrices' last-bit differences, the duplicates summed in
    another order, through the system's condition number)."""
    a, b = old.energy(), new.energy()
    matrix = abs(a - b).max() / abs(a).max()
    x, y = old.whole(), new.whole()
    return float(matrix), float(np.abs(x - y).max() / np.abs(x).max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="interleaved runs per system")
    parser.add_argument("--base", default=BASE, help="git revision of the old path")
    args = parser.parse_args()
    base = base_modules(args.base)
    new_modules = (retarget.energy, retarget.solve, retarget.pipeline)
    print(f"old: {args.base[:12]}; medians over {args.runs} runs of {REPEATS} calls per "
          f"piece (1 of the whole solve), old and new alternating, then over photos "
          f"({', '.join(PHOTOS)}); ms; round = energy + refactor + solve")
    header = "".join(f"{piece:>22}" for piece in PIECES)
    print(f"{'case':<13}{'vertices':>9}{'rounds':>7}{header}")
    ratios: dict[str, list[float]] = {piece: [] for piece in PIECES}
    worst = [0.0, 0.0]
    for case, ratio, aspect in CASES:
        per_photo = []
        for name in PHOTOS:
            system = captured_system(name, ratio, aspect)
            _, final, _, rounds = retarget.pipeline._solve_without_foldovers(*system)
            old = Variant(base["energy"], base["solve"], base["pipeline"], system, final)
            new = Variant(*new_modules, system, final)
            worst = [max(w, d) for w, d in zip(worst, differences(old, new), strict=True)]
            medians = {
                label: {piece: statistics.median(calls) for piece, calls in pieces.items()}
                for label, pieces in timed_pairs(old, new, args.runs).items()
            }
            for pieces in medians.values():
                pieces["round"] = pieces["energy"] + pieces["refactor"] + pieces["solve"]
            per_photo.append(medians | {"rounds": rounds,
                                        "vertices": system[0].vertices.shape[0]})
        cells = []
        for piece in PIECES:
            before = statistics.median(p["old"][piece] for p in per_photo) * 1e3
            after = statistics.median(p["new"][piece] for p in per_photo) * 1e3
            ratios[piece].append(after / before)
            cells.append(f"{before:7.2f} {after:6.2f} {after / before:5.2f}x")
        rounds = statistics.median(p["rounds"] for p in per_photo)
        print(f"{case:<13}{per_photo[0]['vertices']:>9}{rounds:>7g}"
              + "".join(f"{cell:>22}" for cell in cells))
    print(f"{'median ratio':<29}"
          + "".join(f"{statistics.median(ratios[p]):>21.2f}x" for p in PIECES))
    print(f"cells: old ms, new ms, new / old. Largest relative difference, new vs old: "
          f"energy matrix {worst[0]:.1e}, whole-solve solution {worst[1]:.1e}")


if __name__ == "__main__":
    main()
