"""sim.parallel.map_jobs: the same results in worker processes as in this one."""
from common.pool import map_jobs


def test_jobs_give_the_same_results_in_workers_and_here():
    jobs = [{"i": k, "square": k * k} for k in range(6)]
    here = map_jobs(dict, jobs, workers=1, progress=False)
    there = map_jobs(dict, jobs, workers=2, progress=False)
    assert here == jobs and sorted(there, key=lambda r: r["i"]) == jobs
    assert map_jobs(dict, [], workers=2, progress=False) == []
