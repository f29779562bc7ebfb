"""How `tsdob study` cuts its runs into batches (`app.study.engine.plan`)."""

from __future__ import annotations

from dataclasses import replace

from hypothesis import given
from hypothesis import strategies as st

from app.paths import ROOT
from app.study.engine import MAX_AUTO_BATCH, TASKS_PER_WORKER, plan
from app.study.spec import load

SPEC = load(ROOT / "studies" / "bench.toml")


def _check_cover(work: list[list[int]], runs: list[int]) -> None:
    assert [r for b in work for r in b] == runs  # every run once, in order, consecutive
    assert all(work)  # no empty batch
    sizes = [len(b) for b in work]
    assert max(sizes) - min(sizes) <= 1


@given(n=st.integers(1, 3000), workers=st.integers(1, 64), start=st.integers(0, 10_000))
def test_automatic_batches_are_even_bounded_and_whole_rounds(n: int, workers: int, start: int) -> None:
    runs = list(range(start, start + n))
    work = plan(SPEC, runs, workers)
    _check_cover(work, runs)
    assert max(map(len, work)) <= MAX_AUTO_BATCH
    assert len(work) % workers == 0 or len(work) == n  # whole rounds, unless a batch would be empty
    if n >= MAX_AUTO_BATCH * workers * TASKS_PER_WORKER:
        assert len(work) >= workers * TASKS_PER_WORKER


@given(n=st.integers(1, 3000), batch=st.integers(1, 100), workers=st.integers(1, 64))
def test_a_spec_batch_is_an_upper_bound_with_as_few_batches_as_it_allows(
    n: int, batch: int, workers: int
) -> None:
    runs = list(range(n))
    work = plan(replace(SPEC, batch=batch), runs, workers)
    _check_cover(work, runs)
    assert max(map(len, work)) <= batch
    assert len(work) == -(-n // batch)


def test_the_benchmark_case_fills_every_round() -> None:
    work = plan(SPEC, list(range(240)), 2)
    assert [len(b) for b in work] == [15] * 16
    assert [len(b) for b in plan(replace(SPEC, batch=2), list(range(8)), 4)] == [2, 2, 2, 2]
    assert plan(SPEC, [], 2) == []

