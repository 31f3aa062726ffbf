"""Where the evaluation's jobs run: serial, worker processes, and (when installed) Dask or Ray give the same list."""

from __future__ import annotations

import pytest

from onboard.harness.eval import jobs


def _square(x: int) -> int:
    return x * x


def test_process_pool_keeps_the_order_and_one_job_maps_in_process():
    items = list(range(7))
    with jobs.executor("process", 2) as pmap:
        assert pmap(_square, items) == [x * x for x in items]
    with jobs.executor("process", 1) as pmap:
        assert pmap is jobs.serial_map


def test_seed_values():
    assert jobs.seed_values(1, None, 3) == [None] and jobs.seed_values(1, 7, 3) == [7]
    assert jobs.seed_values(3, None, 3) == [3, 4, 5] and jobs.seed_values(2, 10, 3) == [10, 11]


def test_unknown_executor_is_refused():
    with pytest.raises(ValueError, match="unknown executor"):
        with jobs.executor("slurm", 2):
            pass


@pytest.mark.parametrize("kind, module", [("dask", "distributed"), ("ray", "ray")])
def test_cluster_engines_give_the_same_results_when_installed(kind, module):
    pytest.importorskip(module)
    items = list(range(5))
    with jobs.executor(kind, 2) as pmap:
        assert list(pmap(_square, items)) == [x * x for x in items]
