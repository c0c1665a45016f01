"""How many CPU threads a run's torch ops use, and how the threads that wait behave.

``run.threads: auto`` (the default) is resolved once, when the run starts, by :func:`choose_threads`:

    threads = max(1, min(useful, idle))
    useful  = min(cores, 1 + update_macs // MACS_PER_EXTRA_THREAD)   (cores for an update that reads images)
    idle    = round(cores - busy)

``cores`` are the CPUs this process may run on (``os.sched_getaffinity``, capped by a cgroup CPU quota),
``busy`` how many of them other processes kept busy just before, and ``update_macs`` the size of one update:
batch size x the learner's trained parameters, about the multiply-adds of its forward passes over the batch. A
small MLP update (SAC on Pendulum or BipedalWalker: 5e7 to 1e8) gains little from a second thread, and a thread
that has to share its core with another process makes every parallel region wait for it; an update that reads
images, or a 1024-wide one, uses the cores that are free.

``busy`` is sampled from ``/proc/stat`` over ``LOAD_WINDOW_S`` (the jiffies the run's CPUs spent outside idle and
iowait, niced processes and stolen time included), not from ``os.getloadavg()``: the load average is a one-minute
exponential mean, so a run started just after others started (several seeds launched together, or a bench that
starts its busy processes a second before) would still read an idle machine, and one started just after others
ended would read a busy one. Where ``/proc/stat`` cannot be read (not Linux) the one-minute load average stands in. The load
is only sampled when the update could use a second thread, so a small run starts without the wait and resolves to
1 whatever the load.

Waiting threads: torch's OpenMP pool (libgomp in the PyPI wheels, which MKL's threads share) by default spins
``GOMP_SPINCOUNT=300000`` rounds (milliseconds) after each parallel region before it sleeps, longer than a whole
SAC update: between two updates the env step runs while the pool spins on cores other processes need. Sleeping at
once (``OMP_WAIT_POLICY=PASSIVE``) is no better: one update is many parallel regions microseconds apart, and
waking the pool for each one doubled the 2-thread update (BipedalWalker's SAC, 3.9 -> 8.2 ms; bench/roofline.py).
:func:`bounded_openmp_waits` sets ``GOMP_SPINCOUNT=SPIN_COUNT``, a spin of a fraction of a millisecond: long enough
to carry the pool across the gaps between one update's regions, short enough that it sleeps through the env step
and the other processes' time. The user's own ``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT`` is left alone (LLVM's and
Intel's libomp read ``KMP_BLOCKTIME`` instead, which softac does not set). The runtime reads it once, when torch
loads it, so ``softac``'s package ``__init__`` calls it before anything imports torch: every ``softac`` command and
``import softac`` before ``import torch`` get it.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

# One more thread per this many multiply-adds of an update (bench/threads.py measures where a second one pays).
MACS_PER_EXTRA_THREAD = 4e8
LOAD_WINDOW_S = 0.1


@dataclass(frozen=True)
class ThreadChoice:
    threads: int
    reason: str  # a few words for the run's header


# libgomp's spin rounds before a waiting thread sleeps (its default: 300000). bench/threads.py --waits and
# bench/roofline.py --threads 2 measure this against sleeping at once and against libgomp's default.
SPIN_COUNT = 10_000


def bounded_openmp_waits() -> None:
    """OpenMP threads that wait spin briefly (``GOMP_SPINCOUNT=SPIN_COUNT``), then sleep, unless the environment
    already says how they wait (``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT``). Only has an effect before torch is first
    imported."""
    if "OMP_WAIT_POLICY" not in os.environ and "GOMP_SPINCOUNT" not in os.environ:
        os.environ["GOMP_SPINCOUNT"] = str(SPIN_COUNT)


def usable_cpus() -> list[int]:
    """The CPUs this process may run on."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return list(range(os.cpu_count() or 1))


def cgroup_cpu_limit() -> float | None:
    """The CPUs a cgroup v2 quota (``cpu.max``) allows this process, None without one."""
    try:
        with open("/proc/self/cgroup") as f:
            path = next(line.split(":", 2)[2].strip() for line in f if line.startswith("0::"))
        with open(f"/sys/fs/cgroup{path}/cpu.max") as f:
            quota, period = f.read().split()[:2]
        return None if quota == "max" else int(quota) / int(period)
    except (OSError, StopIteration, ValueError, IndexError):
        return None


def usable_cores() -> int:
    cores = len(usable_cpus())
    limit = cgroup_cpu_limit()
    return max(1, min(cores, math.ceil(limit))) if limit else cores


def cpu_jiffies(cpus: list[int], path: str = "/proc/stat") -> tuple[int, int]:
    """(busy, total) jiffies of ``cpus`` since boot, from /proc/stat."""
    wanted = {f"cpu{c}" for c in cpus}
    busy = total = 0
    with open(path) as f:
        for line in f:
            name, *fields = line.split()
            if name not in wanted:
                continue
            # user nice system idle iowait irq softirq steal (guest time is already in user and nice)
            ticks = [int(x) for x in fields[:8]]
            total += sum(ticks)
            busy += sum(ticks) - ticks[3] - ticks[4]
    if not total:
        raise OSError("no CPU of this process in /proc/stat")
    return busy, total


def busy_cores(cpus: list[int] | None = None, window_s: float = LOAD_WINDOW_S) -> tuple[float, str]:
    """How many of ``cpus`` (default: this process's) other processes keep busy now, and where that was read.
    The caller sleeps through the window, so its own share is ~0."""
    cpus = usable_cpus() if cpus is None else cpus
    try:
        busy0, total0 = cpu_jiffies(cpus)
        time.sleep(window_s)
        busy1, total1 = cpu_jiffies(cpus)
        if total1 > total0:
            return len(cpus) * (busy1 - busy0) / (total1 - total0), f"/proc/stat over {window_s:g} s"
    except (OSError, ValueError):
        pass
    try:
        return min(float(len(cpus)), os.getloadavg()[0]), "1-min load average"
    except (OSError, AttributeError):
        return 0.0, "no load figure"


def choose_threads(cores: int, busy: float, update_macs: float) -> int:
    """The rule of ``run.threads: auto`` (module docstring): no more threads than the update can use, nor than
    there are idle cores, and at least one. ``update_macs``: inf for an update that reads images."""
    useful = cores if math.isinf(update_macs) else min(cores, 1 + int(update_macs // MACS_PER_EXTRA_THREAD))
    idle = math.floor(cores - busy + 0.5)
    return max(1, min(useful, idle))


def update_macs(algo, algo_cfg, observation_space) -> float:
    """About the multiply-adds of one update's forward passes: samples per batch x trained parameters (each
    weight of an MLP is used once per sample); inf where an observation leaf is an image (a convolution reuses
    each weight at every position, and a ViT is frozen: parameters say nothing of their cost)."""
    if any(len(space.shape) >= 2 for space in getattr(observation_space, "spaces", {}).values()):
        return math.inf
    import torch

    seen, params = set(), 0
    for value in vars(algo).values():
        if isinstance(value, torch.nn.Module):
            for p in value.parameters():
                if p.requires_grad and id(p) not in seen:
                    seen.add(id(p))
                    params += p.numel()
    samples = getattr(algo_cfg, "batch_size", 1)
    if getattr(algo_cfg, "memory", "none") != "none":  # a recurrent batch counts windows of steps
        samples *= getattr(algo_cfg, "sequence_length", 1) + getattr(algo_cfg, "burn_in", 0)
    return float(samples * params)


def resolve_threads(setting, macs: float, own_workers: int = 0) -> ThreadChoice | None:
    """``run.threads`` as a number of threads for this run: ``auto`` by :func:`choose_threads` from this
    process's cores, their load now (plus ``own_workers``, the run's env processes that step beside its update)
    and the update's size; N as given; 0 (torch's default: one per core) None."""
    if setting != "auto":
        return ThreadChoice(int(setting), "run.threads") if setting else None
    cores = usable_cores()
    size = "images" if math.isinf(macs) else f"{macs:.1e} MAC/update"
    if cores == 1 or choose_threads(cores, own_workers, macs) == 1:
        why = f"{size}, too small for a second thread" if choose_threads(cores, 0.0, macs) == 1 else \
            f"{own_workers} env processes beside the update"
        return ThreadChoice(1, f"auto: {why}" if cores > 1 else "auto: 1 core")
    busy, source = busy_cores()
    n = choose_threads(cores, busy + own_workers, macs)
    beside = f" + {own_workers} env processes" if own_workers else ""
    return ThreadChoice(n, f"auto: {cores} cores, {busy:.1f} busy ({source}){beside}, {size}")
