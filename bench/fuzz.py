"""Fuzz tbuffer's inputs (issue 29, item 1): N seeded cases of scene TOML, TOML text, mesh
and texture files and batch jobs (tests/fuzzing.py), each of which must give an image or
one clear TBufferError; with --surface view, N /frame queries and WebSocket messages of
`tbuffer view` (tests/view_fuzzing.py), each the in-process frame or one clear error.
Prints the case count, the outcomes by kind and every failure (not shrunk: the tests'
runs shrink). Exit status 1 if any case failed.

    python bench/fuzz.py 2000                  # about a minute per thousand (2-core machine)
    python bench/fuzz.py 500 --seed 7          # other cases (the default seed is the tests')
    python bench/fuzz.py 5000 --surface view   # the viewer's queries and messages
"""
from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def main(argv=None) -> dict:
    import fuzzing
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("cases", type=int, nargs="?", default=1000, help="number of cases")
    p.add_argument("--seed", type=int, default=None,
                   help="hypothesis seed (default: derandomized, as the tests)")
    p.add_argument("--surface", choices=("inputs", "view"), default="inputs",
                   help="inputs: scenes, meshes, textures, jobs; view: `tbuffer view` requests")
    args = p.parse_args(argv)
    outcomes, failures = Counter(), []
    if args.surface == "view":
        import view_fuzzing
        with view_fuzzing.serving() as served:
            return run(args, outcomes, failures, view_fuzzing.any_view_case,
                       lambda case: view_fuzzing.check_view_case(served, case),
                       view_fuzzing.FuzzFailure, lambda case: case[0])
    return run(args, outcomes, failures, fuzzing.any_case, fuzzing.check_case,
               fuzzing.FuzzFailure, lambda case: case.kind)


def run(args, outcomes, failures, strategy, check, failure_type, kind_of) -> dict:
    import fuzzing
    from hypothesis import given, seed

    seconds_by_kind = Counter()

    def prop(case):
        t = time.perf_counter()
        try:
            outcome = check(case)
        except failure_type as e:
            failures.append(str(e))
            outcome = "FAILED"
        outcomes[(kind_of(case), outcome.split(":")[0])] += 1
        seconds_by_kind[kind_of(case)] += time.perf_counter() - t

    test = given(strategy)(prop)
    test = fuzzing.fuzz_settings(args.cases, seed_derandomize=args.seed is None)(test)
    if args.seed is not None:
        test = seed(args.seed)(test)
    from unittest import mock
    from tbuffer import spectral
    t0 = time.perf_counter()
    # fuzzed Doppler tables: built, not kept on disk (as in the tests' runs)
    with mock.patch.object(spectral, "cached_doppler_tables", fuzzing._fuzz_doppler_tables):
        test()
    seconds = time.perf_counter() - t0
    n = sum(outcomes.values())
    print(f"fuzz: {n} cases in {seconds:.1f} s, {len(failures)} failed")
    for (kind, outcome), count in sorted(outcomes.items()):
        print(f"  {kind:<10} {outcome:<8} {count}")
    print("  seconds by kind: " + ", ".join(f"{k} {v:.1f}" for k, v in
                                           sorted(seconds_by_kind.items())))
    for i, f in enumerate(failures, 1):
        print(f"--- failure {i}: {f}")
    return {"cases": n, "failures": failures, "seconds": seconds}


if __name__ == "__main__":
    sys.exit(1 if main()["failures"] else 0)
