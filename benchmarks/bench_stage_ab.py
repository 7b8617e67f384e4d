"""The swing's coupled SQP (bench_stage.py [2]: leg 2, N = 100, J_m = 5e-6) timed against another tree,
solve by solve: CPU times that hold on a shared machine.

    python benchmarks/bench_stage_ab.py --against /work/main [--rounds 40]

Three worker processes — the other tree (its own interpreter: ``<tree>/.venv/bin/python`` if present, with
``PYTHONPATH=<tree>``), this tree, and this tree with the per-process pattern caches emptied before each
solve (the first stage of its structure in a process) — each solve the stage once a round, in turn, so the
three see the same load; printed: each one's median, minimum and quartiles of ``time.process_time`` per
solve [ms], the Joule loss (equal: the same optimum), and the paired ratios this / other.
"""

from __future__ import annotations

import argparse
import itertools
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def worker(cold: bool) -> None:  # pragma: no cover (a subprocess)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.path.insert(0, str(HERE))
    from bench_stage import swing

    from kamambare.mechanics.loads import SwingLoad
    from kamambare.optimise.coupled import solve_coupled

    load, p = SwingLoad(2), swing(5e-6)

    def forget() -> None:
        try:
            from kamambare.optimise import banded_sqp, sparse_lu

            banded_sqp._sqp_patterns.clear()
            sparse_lu._kkt_structures.clear()
        except AttributeError:  # (a tree without them)
            pass
        try:
            from kamambare.optimise import banded

            banded.clear_shared_stores()
        except AttributeError:  # (a tree without them)
            pass

    solve_coupled(p, load)
    print("ready", flush=True)
    for _ in sys.stdin:
        if cold:
            forget()
        c0 = time.process_time()
        co = solve_coupled(p, load)
        print(f"{time.process_time() - c0:.6f} {co.energy.joule_J!r}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--against", required=True, help="the other tree (a checkout with its own .venv)")
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--worker", choices=["warm", "cold"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args.worker == "cold")
        return 0
    import numpy as np

    other = Path(args.against).resolve()
    mine = HERE.parent

    def start(tree: Path, mode: str) -> subprocess.Popen:
        py = tree / ".venv" / "bin" / "python"
        env = dict(os.environ, PYTHONPATH=str(tree))
        p = subprocess.Popen([str(py if py.exists() else sys.executable), str(Path(__file__).resolve()),
                              "--against", str(other), "--worker", mode],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=str(tree))
        if p.stdout.readline().strip() != "ready":
            raise SystemExit(f"worker of {tree} did not start")
        return p

    workers = {"other": start(other, "warm"), "this": start(mine, "warm"), "this-cold": start(mine, "cold")}
    times: dict[str, list[float]] = {k: [] for k in workers}
    joule: dict[str, str] = {}
    # the workers' order changes from round to round (every permutation in turn): in a fixed order the
    # one after the cold worker (whose solve empties and rebuilds the caches) was measured ≈ 7 % slower
    # than the same code in the next place (an A/A run: this tree against a copy of itself, 0.928)
    orders = list(itertools.permutations(workers))
    for r in range(args.rounds):
        for k in orders[r % len(orders)]:
            p = workers[k]
            p.stdin.write("go\n")
            p.stdin.flush()
            c, e = p.stdout.readline().split()
            times[k].append(float(c))
            joule[k] = e
    for p in workers.values():
        p.stdin.close()
        p.wait()
    print(f"kamambare bench_stage_ab: the swing's coupled SQP (N = 100, J_m = 5e-6), {args.rounds} rounds, "
          f"this tree {mine} against {other}; CPU per solve")
    for k, v in times.items():
        a = 1e3 * np.array(v)
        print(f"  {k:9s} median {np.median(a):6.1f} ms, min {a.min():6.1f}, quartiles {np.percentile(a, 25):6.1f}"
              f"–{np.percentile(a, 75):6.1f}; Joule {joule[k]} J")
    for k in ("this", "this-cold"):
        r = np.array(times[k]) / np.array(times["other"])
        print(f"  paired {k} / other: median {np.median(r):.3f} (quartiles {np.percentile(r, 25):.3f}–{np.percentile(r, 75):.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
