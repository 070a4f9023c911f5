"""Thread counts of the CPU renderers: torch's intra-op pool and onnxruntime's session pools.

The choice, first that applies:

1. an explicit count: ``Renderer(..., threads=N)``, ``OnnxRenderer(..., threads=N)``,
   ``relight render --threads N``;
2. the environment variable ``RELIGHT_NUM_THREADS`` (a whole number >= 1);
3. ``OMP_NUM_THREADS``, the standard OpenMP variable torch itself honours, where it is set to a
   valid count (its first entry: OpenMP allows a list per nesting level; it is not relight's
   variable, so a value it cannot use is ignored rather than refused);
4. the default: the physical cores this process may run on (its CPU affinity mask, and a cgroup
   CPU quota where one is set) less one left for the rest of the machine
   (:data:`RESERVED_CORES`), at least 1 and at most :data:`MAX_DEFAULT_THREADS`.

Bad explicit counts and bad ``RELIGHT_NUM_THREADS`` values are refused with a ValueError that
names where the value came from and what is allowed.

Waiting. A pool thread that finishes its share of an operation early waits for the others. By
default GNU OpenMP (torch's CPU pool) and onnxruntime *spin* while they wait (GNU OpenMP: about
3 ms, then sleep). On a machine busy with other work the waiting thread then burns the time slice
its descheduled partner needs, and each of the more than 10,000 element-wise operations of a
tiny eager delta render (45,000 ATen calls, profiled) waits milliseconds instead of microseconds:
on the 2-core development machine, shared with other work, such a render took 14-91 s with
torch's defaults and 0.7-0.9 s with passive waiting (issue 11 §6; ``relight bench-contention``;
the spinning process used ~100x the CPU time the render needs). So relight
asks for passive waiting: :func:`prefer_passive_wait` sets ``OMP_WAIT_POLICY=PASSIVE`` before torch
is first imported (only where the variable is unset: a user's own setting wins; GNU OpenMP reads
it once, when torch loads it, so a process that imported torch before relight.render keeps
spinning unless it set the variable itself), and the ONNX runtime turns spinning off in its
session options.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

__all__ = ["THREADS_ENV", "MAX_DEFAULT_THREADS", "RESERVED_CORES", "ONNX_RESERVED_CORES", "MAX_THREADS", "usable_cpus", "default_threads",
           "parse_threads", "threads_arg", "choose_threads", "prefer_passive_wait", "openmp_wait_policy"]

#: The environment variable that sets the thread count when no explicit count is given.
THREADS_ENV = "RELIGHT_NUM_THREADS"
#: Cap of the default. The CPU kernel works on chunks of 2^18 (subsample, sample) pairs
#: (relight.render.renderer.CHUNK_PAIRS) and ATen splits an element-wise operation into pieces of
#: at least 32768 elements (at::internal::GRAIN_SIZE), so at most 2^18 / 2^15 = 8 threads ever
#: share one kernel operation; more only add fork/join cost. (Derived, not measured: the
#: development machine has 2 cores.)
MAX_DEFAULT_THREADS = 8
#: Cores the default leaves to the rest of the machine (the caller, the OS, a web server). With
#: passive waiting each parallel operation pays a thread wake-up (measured ~54 us per operation:
#: the tiny bathroom's delta render has ~14,000 operations above ATen's grain size), and a pool
#: that needs every core waits on whichever thread the scheduler has put aside. Measured on the
#: 2-core development CPU (``relight bench-contention``, median of 3): the tiny bathroom delta
#: 0.59 s idle / 0.94 s beside 2 busy loops / 1.60 s beside 2 torch processes with 1 thread,
#: against 1.25 s / 1.26 s / 3.28 s with 2 passive threads; a 202x270 room, 64 samples, direct:
#: 0.81 s / 1.10 s with 1 thread, 0.62 s / 1.47 s with 2.
RESERVED_CORES = 1
#: The ONNX runtime's reserve. Its graph runs a few large operators per chunk, so a wake-up per
#: operator costs little: on the same CPU, tiny bathroom delta, 2 threads without spinning took
#: 2.28 s and 1 thread 3.9 s on an otherwise idle machine, and beside 2 busy loops 27.9 s against
#: 40.2 s (``relight bench-contention --backend onnx``), so it uses every usable core.
ONNX_RESERVED_CORES = 0
#: Largest explicit count accepted: a sanity bound against typos (each thread has a stack of
#: several MiB); far above the core count of any one machine relight targets.
MAX_THREADS = 1024
#: The OpenMP variable of the thread count (OpenMP 4.5 §4.2), honoured after RELIGHT_NUM_THREADS.
_OMP_THREADS_ENV = "OMP_NUM_THREADS"
#: The OpenMP variable that selects the wait policy (OpenMP 4.5 §4.8) and the value relight prefers.
_WAIT_ENV = "OMP_WAIT_POLICY"
_PASSIVE = "PASSIVE"
_CGROUP_V2 = "/sys/fs/cgroup/cpu.max"
_CGROUP_V1 = ("/sys/fs/cgroup/cpu/cpu.cfs_quota_us", "/sys/fs/cgroup/cpu/cpu.cfs_period_us")


def _affinity() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return list(range(os.cpu_count() or 1))


def _physical_cores(cpus: list[int]) -> int:
    """Distinct (package, core) pairs among ``cpus`` (SMT siblings share a core's vector units);
    the logical count where the topology is not readable."""
    cores = set()
    for c in cpus:
        base = f"/sys/devices/system/cpu/cpu{c}/topology"
        try:
            with open(f"{base}/physical_package_id") as f:
                pkg = f.read().strip()
            with open(f"{base}/core_id") as f:
                core = f.read().strip()
        except OSError:
            return len(cpus)
        cores.add((pkg, core))
    return len(cores) or len(cpus)


def _cgroup_quota() -> int | None:
    """CPUs granted by a cgroup CPU quota (rounded up), or None when there is no quota."""
    try:
        with open(_CGROUP_V2) as f:
            quota, period = f.read().split()[:2]
        if quota != "max":
            return max(1, math.ceil(int(quota) / int(period)))
        return None
    except (OSError, ValueError):
        pass
    try:
        with open(_CGROUP_V1[0]) as f:
            quota = int(f.read())
        with open(_CGROUP_V1[1]) as f:
            period = int(f.read())
        return max(1, math.ceil(quota / period)) if quota > 0 and period > 0 else None
    except (OSError, ValueError):
        return None


def usable_cpus() -> int:
    """Physical cores this process may run on: those of its affinity mask, bounded by a cgroup
    CPU quota where one is set."""
    n = _physical_cores(_affinity())
    q = _cgroup_quota()
    return max(1, min(n, q) if q else n)


def default_threads(reserve: int = RESERVED_CORES) -> int:
    """The default thread count: :func:`usable_cpus` less ``reserve`` cores (at least 1), at most
    :data:`MAX_DEFAULT_THREADS`. The torch renderer reserves :data:`RESERVED_CORES`; the ONNX
    runtime reserves none (:data:`ONNX_RESERVED_CORES`)."""
    return max(1, min(usable_cpus() - reserve, MAX_DEFAULT_THREADS))


def parse_threads(value: object, source: str = "threads") -> int:
    """A thread count from ``value`` (an int, or a string such as an environment variable or a
    CLI argument). ``source`` names where it came from, for the error. ValueError unless it is a
    whole number in 1..MAX_THREADS."""
    hint = (f"use a whole number of threads from 1 to {MAX_THREADS} (the default here is "
            f"{default_threads()}: the usable cores less {RESERVED_CORES}, at most {MAX_DEFAULT_THREADS})")
    if isinstance(value, bool):
        raise ValueError(f"{source}={value!r} is not a thread count; {hint}")
    if isinstance(value, int):
        n = value
    elif isinstance(value, str):
        try:
            n = int(value.strip(), 10)
        except ValueError:
            raise ValueError(f"{source}={value!r} is not a whole number; {hint}") from None
    else:
        raise ValueError(f"{source}={value!r} is not a thread count; {hint}")
    if not 1 <= n <= MAX_THREADS:
        raise ValueError(f"{source}={value!r} is out of range; {hint}")
    return n


def threads_arg(text: str) -> int:
    """argparse type of ``--threads``: :func:`parse_threads`, its error as argparse's one line."""
    try:
        return parse_threads(text, "--threads")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def choose_threads(threads: int | str | None = None, reserve: int = RESERVED_CORES) -> int:
    """The thread count to use: ``threads`` if given, else ``RELIGHT_NUM_THREADS`` if set (and not
    empty), else a valid ``OMP_NUM_THREADS``, else :func:`default_threads` (module docstring).
    ValueError on a bad explicit count or RELIGHT_NUM_THREADS."""
    if threads is not None:
        return parse_threads(threads, "threads")
    env = os.environ.get(THREADS_ENV, "")
    if env.strip():
        return parse_threads(env, THREADS_ENV)
    omp = os.environ.get(_OMP_THREADS_ENV, "").split(",")[0]
    try:
        return parse_threads(omp, _OMP_THREADS_ENV)
    except ValueError:
        return default_threads(reserve)


def prefer_passive_wait() -> None:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` unless it is set already or torch is imported already
    (GNU OpenMP reads the variable once, when torch loads it). Called by relight.render before it
    imports torch."""
    if "torch" not in sys.modules:
        os.environ.setdefault(_WAIT_ENV, _PASSIVE)


def openmp_wait_policy() -> str:
    """How torch's OpenMP pool waits, as far as this process can tell: the value of
    OMP_WAIT_POLICY (lower case), or ``"spin"`` when it is unset (GNU OpenMP's default: spin a
    while, then sleep)."""
    v = os.environ.get(_WAIT_ENV, "").strip().lower()
    return v or "spin"
