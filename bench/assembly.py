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
run in one process. Old and new alternate in every run (the order flips each run: the
machine's speed drifts); printed are medians over runs, then over photos, in ms, and
new / old. The largest differences of the matrices and solutions are checked first.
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
#: Calls per timing of a round's piece (their mean); the whole solve is timed once.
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
        captured.append(args)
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
        self.energy, self.solve, self.pipeline, self.system = energy, solve, pipeline, system
        grid, coordinates, weights, constraints, *_rest, line_matrix = system
        self.final = final
        first = energy.conformal_energy_matrix(grid, coordinates, weights)
        self.solver = solve.ConformalSolver(first, constraints, extra=line_matrix)
        self.matrix = energy.conformal_energy_matrix(grid, coordinates, self.final)
        self.solver.refactor(self.matrix, probe=False)

    def energy_matrix(self):
        grid, coordinates = self.system[:2]
        return self.energy.conformal_energy_matrix(grid, coordinates, self.final)

    def blocks(self):
        solver = self.solver
        if hasattr(solver, "_blocks"):
            return solver._blocks.split(self.matrix)
        solver._core._split(self.solve._real_form(self.matrix, solver._extra))
        return solver._core.q_ff, solver._core.q_fa

    def refactor(self):
        self.solver.refactor(self.matrix, probe=False)

    def solved(self):
        return self.solver.solve()

    def whole(self):
        return self.pipeline._solve_without_foldovers(*self.system)[0]


def seconds(function, repeats: int) -> float:
    tic = time.perf_counter()
    for _ in range(repeats):
        function()
    return (time.perf_counter() - tic) / repeats


def timed_run(path: Variant) -> dict[str, float]:
    times = {
        "energy": seconds(path.energy_matrix, REPEATS),
        "blocks": seconds(path.blocks, REPEATS),
        "refactor": seconds(path.refactor, REPEATS),
        "solve": seconds(path.solved, REPEATS),
        "whole": seconds(path.whole, 1),
    }
    times["round"] = times["energy"] + times["refactor"] + times["solve"]
    return times


def differences(old: Variant, new: Variant) -> tuple[float, float]:
    """Largest relative differences of the energy matrices and of the whole solves'
    solutions (which see the matrices' last-bit differences, the duplicates summed in
    another order, through the system's condition number)."""
    a, b = old.energy_matrix(), new.energy_matrix()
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
    print(f"old: {args.base[:12]}; medians over {args.runs} interleaved runs, then over "
          f"photos ({', '.join(PHOTOS)}); ms; pieces the mean of {REPEATS} calls")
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
            runs: dict[str, list[dict[str, float]]] = {"old": [], "new": []}
            for run in range(args.runs):
                order = (("old", old), ("new", new)) if run % 2 == 0 else (
                    ("new", new), ("old", old))
                for label, path in order:
                    runs[label].append(timed_run(path))
            per_photo.append({
                label: {piece: statistics.median(t[piece] for t in times)
                        for piece in PIECES}
                for label, times in runs.items()
            } | {"rounds": rounds, "vertices": system[0].vertices.shape[0]})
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
