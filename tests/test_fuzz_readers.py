"""Mutation fuzzing of every binary reader (tests/fuzz_corpus.py, docs/robustness.md): each of a
fixed-seed corpus of damaged files reads into a valid Log or fails with one line naming the
file; never another exception, a hang or a memory blow-up (the worker has an address-space
limit). FLOWODOM_FUZZ_MUTANTS=5000 (and FLOWODOM_FUZZ_SEED) runs a longer campaign."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

from fuzz_corpus import MUTATIONS, campaign

MUTANTS = int(os.environ.get("FLOWODOM_FUZZ_MUTANTS", "252"))  # 4 of each seed and mutation
SEED = int(os.environ.get("FLOWODOM_FUZZ_SEED", "0"))
SEEDS = 9


def test_every_mutant_reads_or_fails_in_one_line(tmp_path: Path) -> None:
    results = list(campaign(SEED, 0, MUTANTS, tmp_path))
    assert [r.index for r in results] == list(range(MUTANTS))
    bad = [f"{r.index} {r.seed_name} {r.mutation}: {r.status} {r.detail}" for r in results]
    bad = [b for b, r in zip(bad, results, strict=True) if r.status not in ("log", "error")]
    assert not bad, "\n".join(bad)
    # The corpus is not degenerate: every seed meets every mutation, and every seed both
    # survives some mutants (a valid Log) and is refused for others.
    pairs = Counter((r.seed_name, r.mutation) for r in results)
    assert len(pairs) == SEEDS * len(MUTATIONS)
    outcomes = {(r.seed_name, r.status) for r in results}
    for name in {r.seed_name for r in results}:
        assert {(name, "log"), (name, "error")} <= outcomes, name
