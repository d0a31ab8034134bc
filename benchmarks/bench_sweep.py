"""Benchmark of the sweep engine (``make bench-sweep``); figures go to docs/performance.md by hand.

Default: one radius of the paper grid (196 runs) with --jobs 1 and --jobs 2, side by side (ABBA),
each into a fresh database through the real ``cbfsweep run`` command: wall time, runs/s,
speed-up, database and Parquet size per run, and peak memory (VmHWM) of the parent and of each
worker process, sampled from /proc while it runs.

``--full DB``: the whole paper sweep (1764 runs) with --jobs 2 into DB, the same figures.

``--against WORKTREE``: the wall time of this version against another checkout (for example
``git worktree add /tmp/base <commit>``), run through its own ``cbfsweep run`` (PYTHONPATH set
to the worktree), in ABBA order on ``--grid`` (default: the paper grid, --jobs 2), each into a
fresh database; then ``compare_sweeps.py`` on the two databases of the last pair (every metric
to 1e-9 relative, every outcome identical). ``--per-step``: the effective cost per simulated
step, wall × jobs / (runs × steps), of a one-radius 49-run grid with --jobs 1 (both versions
with ``--against``). ``--scenario FILE``: the sweeps of ``--against`` run that scenario
(e.g. ``bodies = "arm"`` for the whole arm).

``--samples N``: the cost of a sampled sweep (``run --samples N``, the plants of
``--uncertainty``, default ``docs/uncertainty/ur10.toml``) against the nominal sweep of the same
``--grid`` (default the paper grid, ``--jobs``), side by side in ABBA order (``--order ABA``
when the sampled sweep is long), each into a fresh
database: wall times and their ratio, which the N + 1 plants' runs set against one plant's.

``make bench-sweep AGAINST=WORKTREE [BENCH_ARGS=...]`` runs ``--against``;
``make bench-robust [GRID=...] [SAMPLES=16]`` runs ``--samples``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
CBFSWEEP = Path(sys.executable).with_name("cbfsweep")


def _status_kb(pid: int, field: str) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _cpu_s(pid: int) -> float | None:
    """utime + stime of a process [s]."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return out


class TreeMonitor:
    """Samples VmHWM/VmRSS of a process and its direct children every ``period`` seconds."""

    def __init__(self, pid: int, period: float = 0.5) -> None:
        self.pid, self.period = pid, period
        self.peak: dict[int, int] = {}
        self.rss_samples: dict[int, list[tuple[float, int]]] = {}
        self.names: dict[int, str] = {}
        self.cpu: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self.started = time.perf_counter()

    def _loop(self) -> None:
        while not self._stop.is_set():
            for pid in [self.pid, *_children(self.pid)]:
                hwm, rss, cpu = _status_kb(pid, "VmHWM"), _status_kb(pid, "VmRSS"), _cpu_s(pid)
                if hwm is None or rss is None or cpu is None:
                    continue
                self.cpu[pid] = cpu
                if pid not in self.names:
                    try:
                        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
                        self.names[pid] = cmd.decode(errors="replace")
                    except OSError:
                        self.names[pid] = "?"
                self.peak[pid] = max(self.peak.get(pid, 0), hwm)
                t = time.perf_counter() - self.started
                self.rss_samples.setdefault(pid, []).append((t, rss))
            self._stop.wait(self.period)

    def __enter__(self) -> TreeMonitor:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def summary(self) -> dict[str, Any]:
        workers = {p: kb for p, kb in self.peak.items() if "LokyProcess" in self.names.get(p, "")}
        flat = {}
        for pid in workers:
            samples = [kb for _, kb in self.rss_samples[pid]]
            if len(samples) >= 4:
                quarter = len(samples) // 4
                flat[pid] = {
                    "rss_mb_at_25%": samples[quarter] / 1024,
                    "rss_mb_at_end": samples[-1] / 1024,
                }
        return {
            "parent_cpu_s": self.cpu.get(self.pid, 0.0),
            "worker_cpu_s": sorted(self.cpu[p] for p in workers),
            "parent_peak_mb": self.peak.get(self.pid, 0) / 1024,
            "worker_peak_mb": sorted(kb / 1024 for kb in workers.values()),
            "worker_rss_25pct_vs_end_mb": list(flat.values()),
        }


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def sweep(
    grid: str,
    db: Path,
    jobs: int,
    worktree: Path | None = None,
    scenario: Path | None = None,
    extra: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Run ``cbfsweep run`` once and measure it (of ``worktree``'s version when given)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    if worktree is not None:
        env["PYTHONPATH"] = str(worktree)
    command = [str(CBFSWEEP), "run", "--grid", grid, "--db", str(db), "--jobs", str(jobs), "--json"]
    if scenario is not None:
        command += ["--scenario", str(scenario)]
    command += list(extra)
    started = time.perf_counter()
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env)
    with TreeMonitor(process.pid) as monitor:
        out, _ = process.communicate()
    wall = time.perf_counter() - started
    if process.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed with exit code {process.returncode}")
    summary = json.loads(out)
    n = summary["simulated"]
    from cbfsweep.results.store import trajectory_dir

    sidecars = [p for p in db.parent.glob(db.name + "-*") if p.is_file()]  # -wal, -shm
    sqlite_bytes = _size(db) + sum(_size(p) for p in sidecars)
    parquet_bytes = _size(trajectory_dir(db))
    return {
        "grid": grid,
        "jobs": jobs,
        "runs": n,
        "wall_s": wall,
        "runs_per_s": n / wall,
        "sqlite_mb": sqlite_bytes / 1e6,
        "parquet_mb": parquet_bytes / 1e6,
        "parquet_kb_per_run": parquet_bytes / 1e3 / max(n, 1),
        "counts": {k: summary[k] for k in ("good", "collided", "stalled", "diverged", "failed")},
        **monitor.summary(),
    }


def one_radius_grid(folder: Path, r_o: float, half: int) -> str:
    """Half ``half`` (0 or 1) of the paper's gain pairs at one radius: every other κ1, all κ2."""
    sys.path.insert(0, str(ROOT))
    from cbfsweep.pipeline.grids import PAPER_GAINS

    path = folder / f"paper_r{r_o:g}_{half}.toml"
    k1s = ", ".join(f"{g:g}" for g in PAPER_GAINS[half::2])
    k2s = ", ".join(f"{g:g}" for g in PAPER_GAINS)
    path.write_text(
        f'[grid]\nname = "paper-r{r_o:g}-{half}"\nr_o = [{r_o}]\nk1 = [{k1s}]\nk2 = [{k2s}]\n'
    )
    return str(path)


def grid_49(folder: Path, r_o: float) -> str:
    """Every other paper gain on both axes at one radius: 7 × 7 = 49 runs."""
    sys.path.insert(0, str(ROOT))
    from cbfsweep.pipeline.grids import PAPER_GAINS

    gains = ", ".join(f"{g:g}" for g in PAPER_GAINS[::2])
    path = folder / f"paper49_r{r_o:g}.toml"
    path.write_text(
        f'[grid]\nname = "paper49-r{r_o:g}"\nr_o = [{r_o}]\nk1 = [{gains}]\nk2 = [{gains}]\n'
    )
    return str(path)


def against(
    worktree: Path, grid: str, jobs: int, per_step: bool, r_o: float, scenario: Path | None
) -> None:
    """ABBA: A = ``worktree``'s version, B = this one."""
    from cbfsweep.core.config import Scenario

    steps = Scenario().steps
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if per_step:
            grid, jobs = grid_49(folder, r_o), 1
        wall: dict[str, list[float]] = {"A": [], "B": []}
        dbs: dict[str, Path] = {}
        for step, side in enumerate("ABBA"):
            db = folder / f"{step}{side}.sqlite"
            result = sweep(grid, db, jobs, worktree if side == "A" else None, scenario)
            wall[side].append(result["wall_s"])
            dbs[side] = db
            us = result["wall_s"] * jobs / (result["runs"] * steps) * 1e6
            print(
                f"{step} {side}: {result['runs']} runs in {result['wall_s']:.1f} s "
                f"({us:.2f} µs per simulated step), load {os.getloadavg()[0]:.2f}",
                flush=True,
            )
        a, b = (sum(wall[side]) / len(wall[side]) for side in "AB")
        print(f"A = {worktree}: {a:.1f} s, B = this version: {b:.1f} s; B/A = {b / a:.3f}")
        subprocess.run(
            [
                sys.executable,
                str(ROOT / "benchmarks" / "compare_sweeps.py"),
                str(dbs["A"]),
                str(dbs["B"]),
            ],
            check=False,
        )


def sampled(grid: str, jobs: int, samples: int, uncertainty: Path, order: str = "ABBA") -> None:
    """``order`` (ABBA, or ABA when B is long): A = the nominal sweep of ``grid``, B = the same
    grid with ``samples`` plants; each side's time is the mean of its sweeps."""
    extra = ("--samples", str(samples), "--seed", "0", "--uncertainty", str(uncertainty))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        wall: dict[str, list[float]] = {"A": [], "B": []}
        runs: dict[str, int] = {}
        for step, side in enumerate(order):
            db = folder / f"{step}{side}.sqlite"
            result = sweep(grid, db, jobs, extra=extra if side == "B" else ())
            wall[side].append(result["wall_s"])
            runs[side] = result["runs"]
            print(
                f"{step} {side}: {result['runs']} runs in {result['wall_s']:.1f} s "
                f"({result['runs_per_s']:.2f} runs/s), load {os.getloadavg()[0]:.2f}",
                flush=True,
            )
        a, b = (sum(wall[side]) / len(wall[side]) for side in "AB")
        per_run = (b / runs["B"]) / (a / runs["A"])
        print(
            f"grid {grid}, jobs {jobs}: nominal {a:.1f} s ({runs['A']} runs), {samples} samples "
            f"{b:.1f} s ({runs['B']} runs); B/A = {b / a:.2f}x (goal <= 20x for 16 samples); "
            f"per run {per_run:.2f}x ({order})"
        )


def warm_kernel() -> None:
    """Compile (or load) this version's simulation kernel once, untimed: the first run on a
    machine compiles it (about a minute), which no timed sweep may include."""
    subprocess.run(
        [str(CBFSWEEP), "simulate", "--json"], check=True, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--full", type=Path, help="run the whole paper grid into this database")
    parser.add_argument("--r-o", type=float, default=0.2, help="radius of the subset [m]")
    parser.add_argument("--against", type=Path, help="another checkout to time against (ABBA)")
    parser.add_argument("--grid", default="paper", help="grid of --against")
    parser.add_argument("--jobs", type=int, default=2, help="jobs of --against")
    parser.add_argument("--per-step", action="store_true", help="µs per step, 49 runs, jobs 1")
    parser.add_argument("--scenario", type=Path, help="scenario TOML of --against's sweeps")
    parser.add_argument("--samples", type=int, help="a sampled sweep of --grid against nominal")
    parser.add_argument(
        "--order", choices=("ABBA", "ABA"), default="ABBA", help="order of --samples' sweeps"
    )
    parser.add_argument(
        "--uncertainty",
        type=Path,
        default=ROOT / "docs" / "uncertainty" / "ur10.toml",
        help="[uncertainty] of --samples",
    )
    args = parser.parse_args()
    warm_kernel()
    if args.samples is not None:
        sampled(args.grid, args.jobs, args.samples, args.uncertainty, args.order)
        return
    if args.against is not None:
        against(args.against, args.grid, args.jobs, args.per_step, args.r_o, args.scenario)
        return
    if args.full is not None:
        if args.full.exists():
            raise SystemExit(f"{args.full} exists; the benchmark needs a fresh database")
        result = sweep("paper", args.full, 2)
        print(json.dumps({**result, "loadavg_after": os.getloadavg()}, indent=2))
        return
    # ABBA order (jobs 1, 2, 2, 1 over the two halves of the 196 runs) so that a drift in the
    # load of this shared machine hits both sides alike.
    results: dict[int, list[dict[str, Any]]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for step, (jobs, half) in enumerate([(1, 0), (2, 0), (2, 1), (1, 1)]):
            grid = one_radius_grid(folder, args.r_o, half)
            result = sweep(grid, folder / f"step{step}_jobs{jobs}.sqlite", jobs)
            result["loadavg_after"] = os.getloadavg()
            print(json.dumps(result, indent=2), flush=True)
            results[jobs].append(result)
    n = sum(r["runs"] for r in results[1])
    wall = {jobs: sum(r["wall_s"] for r in results[jobs]) for jobs in (1, 2)}
    print(
        f"r_o = {args.r_o} m, {n} runs: jobs 1 {wall[1]:.1f} s ({n / wall[1]:.2f} runs/s), "
        f"jobs 2 {wall[2]:.1f} s ({n / wall[2]:.2f} runs/s): speed-up {wall[1] / wall[2]:.2f}x "
        "(each includes the command's start, ~3 s, and for jobs 2 the workers' start)"
    )


if __name__ == "__main__":
    main()
