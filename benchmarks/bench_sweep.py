"""The sweep engine's throughput and overhead on this machine (dsa_mj/sweep/run.py on dask.distributed).

    python -m benchmarks.bench_sweep [--tasks 6] [--smoke]

For N fast_positioning tasks (the paper's controllers, seeds 0..N-1, nominal rig):

* sequential: each task in this process, one after the other, without figures as a sweep's tasks
  run (the reference figures, and the task time without any engine);
* 1 and 2 local workers: the same tasks through ``execute_all`` (dask, parquet parts), after one
  warm-up run in every worker (kernels loaded). Tasks per minute; the engine's overhead per task,
  (wall time - the tasks' own time in the worker) / N with 1 worker; the speed-up 2 vs 1 workers;
  each worker's resident and peak memory;
* identity: every figure of every task equal to the sequential run's.

The machine may be shared: the load average and the CPU time that other processes used during each
phase are printed beside the figures (targets: >= 1.7x with 2 workers on an idle 2-core machine,
overhead < 5 % of a fast_positioning run).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import psutil

from dsa_mj.sweep import cluster
from dsa_mj.sweep.run import execute_all, execute_task
from dsa_mj.sweep.spec import parse_spec
from dsa_mj.sweep.store import ROW_PREFIX, sim_columns
from experiments.common import RunOptions
from experiments.run import run_experiment

META = ("task_id", "experiment", "seed", "smoke", "design", "status", "error", "wall_s", "worker")


class CpuMeter:
    """CPU seconds used by the whole machine and by this process tree over a phase."""

    def __enter__(self):
        self.t0, self.machine0, self.ours0 = time.perf_counter(), self._machine(), self._ours()
        self.load0 = os.getloadavg()[0]
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.t0
        self.machine = self._machine() - self.machine0
        self.ours = self._ours() - self.ours0
        self.load1 = os.getloadavg()[0]

    @staticmethod
    def _machine() -> float:
        t = psutil.cpu_times()
        return t.user + t.nice + t.system + t.irq + t.softirq + getattr(t, "steal", 0.0)

    @staticmethod
    def _ours() -> float:
        me = psutil.Process()
        total = 0.0
        for p in [me, *me.children(recursive=True)]:
            try:
                c = p.cpu_times()
                total += c.user + c.system
            except psutil.NoSuchProcess:
                pass
        return total

    def describe(self) -> str:
        others = max(self.machine - self.ours, 0.0) / self.wall
        return (f"load average {self.load0:.1f} -> {self.load1:.1f}; other processes used "
                f"{others:.2f} of {psutil.cpu_count()} cores")


def worker_memory() -> dict[str, float]:
    """This worker's resident and peak resident memory, MiB."""
    import resource

    return {"rss_mib": psutil.Process().memory_info().rss / 2**20,
            "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def spin(n: int) -> float:
    """A CPU-bound pure-Python loop; its wall time, s."""
    t0 = time.perf_counter()
    total = 0
    for i in range(n):
        total += i * i
    return time.perf_counter() - t0


def machine_parallelism(n: int = 20_000_000) -> float:
    """Throughput of two CPU-bound processes at once over one alone, on this machine now (2.0: two
    idle cores). What any engine can reach with 2 workers at best."""
    import multiprocessing

    alone = spin(n)
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(spin, [1000, 1000])  # started
        t0 = time.perf_counter()
        pool.map(spin, [n, n])
        both = time.perf_counter() - t0
    return 2 * alone / both


def cpu_seconds() -> float:
    """CPU time this worker process has used, s."""
    c = psutil.Process().cpu_times()
    return c.user + c.system


def warm_up() -> float:
    """One untimed run in this worker (imports, numba kernels, the design cache); its wall time, s."""
    task = parse_spec({"experiment": "fast_positioning", "smoke": True, "seeds": [10_000]}).tasks()[0]
    t0 = time.perf_counter()
    execute_task(task)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_sweep")
    p.add_argument("--tasks", type=int, default=6, help="tasks per measurement (default 6)")
    p.add_argument("--smoke", action="store_true", help="smoke runs (a quick check of the benchmark)")
    a = p.parse_args(argv)
    tasks = parse_spec({"experiment": "fast_positioning", "smoke": a.smoke,
                        "seeds": {"start": 0, "stop": a.tasks}}).tasks()
    print(f"{len(tasks)} fast_positioning tasks ({'smoke' if a.smoke else 'full'} runs), "
          f"{psutil.cpu_count()} cores")

    warm_up()
    seq: dict[str, dict] = {}
    with CpuMeter() as m_seq, tempfile.TemporaryDirectory() as tmp:
        walls = []
        for t in tasks:
            t0 = time.perf_counter()
            options = RunOptions(seed=t.seed, smoke=t.smoke, out=Path(tmp), rerun="off", quiet=True,
                                 figures=False)
            r = run_experiment(t.experiment, options, params=t.rig, design_params=t.design_rig)
            walls.append(time.perf_counter() - t0)
            seq[t.task_id] = sim_columns(r["sim"])
    t_task = sum(walls) / len(walls)
    print(f"sequential, in this process: {t_task:.2f} s per task ({min(walls):.2f}-{max(walls):.2f}), "
          f"{60 / t_task:.1f} tasks/min; {m_seq.describe()}")

    rate, cpu = {}, {}
    capacity = [machine_parallelism()]
    for n in (1, 2):
        with cluster.open_client(workers=n, preload=("dsa_mj.sweep.run", "dsa_mj.loop.compiled",
                                                     "experiments.fast_positioning")) as client:
            t0 = time.perf_counter()
            warm = client.run(warm_up)
            t_warm = time.perf_counter() - t0
            cpu0 = client.run(cpu_seconds)
            with CpuMeter() as m, tempfile.TemporaryDirectory() as out:
                rows = execute_all(client, tasks, Path(out))
            cpu[n] = sum(client.run(cpu_seconds).values()) - sum(cpu0.values())
            memory = client.run(worker_memory)
        in_tasks = sum(r["wall_s"] for r in rows)
        rate[n] = len(tasks) / m.wall * 60
        overhead = (m.wall * n - in_tasks) / len(tasks)
        same = all(r["status"] == "ok" and {k: v for k, v in r.items() if k not in META and not k.startswith(
            ("check.", ROW_PREFIX))} == seq[r["task_id"]] for r in rows)
        mem = ", ".join(f"{v['rss_mib']:.0f} MiB (peak {v['peak_mib']:.0f})" for v in memory.values())
        print(f"{n} worker{'s' * (n > 1)}: {rate[n]:.1f} tasks/min ({m.wall:.1f} s for {len(tasks)}); "
              f"task time in the workers {in_tasks / len(tasks):.2f} s; "
              f"{'engine overhead' if n == 1 else 'engine overhead and idle tail'} per task "
              f"{overhead * 1e3:.0f} ms = {100 * overhead / (in_tasks / len(tasks)):.1f} % of a task; "
              f"warm-up {max(warm.values()):.1f} s per worker ({t_warm:.1f} s wall); "
              f"CPU per task {cpu[n] / len(tasks):.2f} s; memory per worker: {mem}; "
              f"figures identical to the sequential runs: {same}; {m.describe()}")
    capacity.append(machine_parallelism())
    print(f"the machine now: two CPU-bound processes get {capacity[0]:.2f}x / {capacity[1]:.2f}x (before / "
          "after) the throughput of one (2.00 on two idle cores)")
    print(f"speed-up, 2 workers vs 1: {rate[2] / rate[1]:.2f}x (target >= 1.7 on an idle machine); "
          f"CPU time per task, 2 vs 1 workers: {cpu[2] / cpu[1]:.2f} (1.00: the workers do not slow each "
          f"other down); projected for two idle cores: {2 * cpu[1] / cpu[2]:.2f}x")


if __name__ == "__main__":
    main()
