"""Friction-limit stress sweep: the course once per (friction, strategy/solver, push), in parallel.

Runs execute through a ``concurrent.futures`` executor: a process pool on this machine by
default, or a Dask distributed cluster (``dask_address``), whose ``Client.get_executor()``
is the same interface.  A run that raises in a worker is recorded with its error and the
sweep goes on; a worker process that dies takes its pool down, so the runs still pending
on it are recorded as failed and the sweep goes on with a fresh pool.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import itertools
import math
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError

RECORD_FIELDS = (
    "friction", "strategy", "solver", "push", "completed", "fell", "max_friction_ratio",
    "max_slip_speed_mps", "avg_com_speed_mps", "fallbacks", "sim_time_s", "error",
)  # fmt: skip


@dataclass(frozen=True)
class RunSpec:
    course: str
    friction: float
    strategy: str
    solver: str | None
    push: tuple[float, float, float] | None
    speed_mps: float = 5.0
    duration_s: float = 10.0
    gains: str = "tuned"


def parse_strategies(text: str) -> list[tuple[str, str | None]]:
    """``"closed-form,qp:proxqp-native,auto"`` -> [(strategy, solver)]; ``qp`` alone uses proxqp-native."""
    from ..distribution import STRATEGIES
    from ..distribution.solvers import check_solver_name

    out = []
    for item in [t.strip() for t in text.split(",") if t.strip()]:
        name, _, solver = item.partition(":")
        if name not in STRATEGIES:
            raise InvalidInputError(f"unknown strategy {name!r} in --strategies; choose from {', '.join(STRATEGIES)}")
        if name == "closed-form":
            out.append((name, None))
        else:
            out.append((name, check_solver_name(solver or "proxqp-native")))
    if not out:
        raise InvalidInputError("--strategies is empty")
    return out


def parse_frictions(text: str) -> list[float]:
    vals = []
    for t in [t.strip() for t in text.split(",") if t.strip()]:
        try:
            v = float(t)
        except ValueError:
            raise InvalidInputError(f"--friction: {t!r} is not a number") from None
        if not (math.isfinite(v) and v > 0):
            raise InvalidInputError(f"--friction: {t!r} must be > 0")
        vals.append(v)
    if not vals:
        raise InvalidInputError("--friction: the friction list is empty")
    return vals


def parse_pushes(items: list[str] | None) -> list[tuple[float, float, float] | None]:
    if not items:
        return [None]
    out = []
    for t in items:
        parts = t.split(",")
        try:
            f = tuple(float(x) for x in parts)
        except ValueError:
            raise InvalidInputError(f"--push {t!r}: expected 'fx,fy,fz' in N") from None
        if len(f) != 3 or not all(math.isfinite(x) for x in f):
            raise InvalidInputError(f"--push {t!r}: expected three finite numbers 'fx,fy,fz' in N")
        out.append(f)
    return out


def run_one(spec: RunSpec) -> dict:
    """Worker entry point: one course run -> one record.  Never raises."""
    rec = _failed_record(spec, "")
    try:
        from ..sim import RunConfig, simulate
        from ..terrain import Push, load_course

        course = load_course(spec.course).with_friction(spec.friction)
        if spec.push is not None:
            course = course.with_pushes(course.pushes + (Push(t=1.0, force=spec.push, duration=0.1),))
        m = simulate(
            RunConfig(
                course,
                strategy=spec.strategy,
                solver=spec.solver,
                gains=spec.gains,
                speed_mps=spec.speed_mps,
                duration_s=spec.duration_s,
            )  # fmt: skip
        ).metrics
        for k in ("completed", "fell", "max_friction_ratio", "max_slip_speed_mps", "avg_com_speed_mps", "fallbacks",
                  "sim_time_s"):  # fmt: skip
            rec[k] = m[k]
    except Exception as exc:  # noqa: BLE001 - a failed run is a record, not the end of the sweep
        rec["error"] = f"{type(exc).__name__}: {exc}"
        rec["traceback"] = traceback.format_exc(limit=5)
    return rec


def _executor(workers: int, dask_address: str | None):
    if dask_address is None:
        return cf.ProcessPoolExecutor(max_workers=workers), None
    try:
        from distributed import Client
    except ImportError:
        raise InvalidInputError("--dask needs the 'dask' extra: pip install 'lwhr_qp[dask]'") from None
    try:
        client = Client(dask_address, timeout="3s")
    except Exception as exc:  # noqa: BLE001 - unreachable scheduler
        raise InvalidInputError(
            f"--dask {dask_address}: cannot reach the Dask scheduler ({type(exc).__name__})"
        ) from None
    return client.get_executor(pure=False), client


def run_sweep(specs: list[RunSpec], workers: int = 2, dask_address: str | None = None, progress: bool = True,
              client=None, runner=None) -> list[dict]:  # fmt: skip
    """Run every spec; results in the order of ``specs``.

    ``client``: an existing ``distributed.Client`` (tests pass a ``LocalCluster``'s).
    ``runner``: the picklable worker function, :func:`run_one` by default.
    """
    runner = runner or run_one
    if workers < 1:
        raise InvalidInputError(f"--workers {workers}: must be >= 1")
    results: dict[int, dict] = {}
    suspects: list[int] = []
    own_client = None
    if client is not None:
        ex = client.get_executor(pure=False)
    else:
        ex, own_client = _executor(workers, dask_address)  # fails fast on an unreachable scheduler
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), unit="run", desc="stress sweep")
    try:
        futures = {ex.submit(runner, spec): i for i, spec in enumerate(specs)}
        for fut in cf.as_completed(futures):
            i = futures[fut]
            try:
                results[i] = fut.result()
            except cf.process.BrokenProcessPool:
                suspects.append(i)  # this run or a neighbour killed the pool: retried alone below
                continue
            except Exception as exc:  # noqa: BLE001 - e.g. a Dask worker killed while running it
                results[i] = _failed_record(specs[i], f"worker died: {type(exc).__name__}: {exc}")
            if bar is not None:
                bar.update(1)
    finally:
        if own_client is not None:
            own_client.close()
        elif client is None:
            ex.shutdown(wait=True, cancel_futures=True)
    for i in sorted(suspects):  # isolate the run that killed its worker
        with cf.ProcessPoolExecutor(max_workers=1) as solo:
            try:
                results[i] = solo.submit(runner, specs[i]).result()
            except Exception as exc:  # noqa: BLE001
                results[i] = _failed_record(specs[i], f"worker process died: {type(exc).__name__}: {exc}")
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return [results[i] for i in range(len(specs))]


def _failed_record(spec: RunSpec, error: str) -> dict:
    return {
        "friction": spec.friction, "strategy": spec.strategy, "solver": spec.solver or "",
        "push": "" if spec.push is None else ",".join(f"{x:g}" for x in spec.push), "completed": False,
        "fell": False, "max_friction_ratio": float("nan"), "max_slip_speed_mps": float("nan"),
        "avg_com_speed_mps": float("nan"), "fallbacks": 0, "sim_time_s": 0.0, "error": error,
    }  # fmt: skip


def build_specs(course: str, frictions, strategies, pushes, **kw) -> list[RunSpec]:
    return [
        RunSpec(course=course, friction=f, strategy=s, solver=sv, push=p, **kw)
        for f, (s, sv), p in itertools.product(frictions, strategies, pushes)
    ]


def summarise(records: list[dict]) -> dict:
    """Lowest friction each strategy (and push) completes the course at, and cone respect."""
    out = {}
    keys = sorted({(r["strategy"], r["solver"], r["push"]) for r in records})
    for s, sv, p in keys:
        rows = [r for r in records if (r["strategy"], r["solver"], r["push"]) == (s, sv, p)]
        done = sorted(r["friction"] for r in rows if r["completed"] and not r["error"])
        label = s + (f" ({sv})" if sv else "") + (f" push {p}" if p else "")
        ratios = [r["max_friction_ratio"] for r in rows if r["completed"]]
        out[label] = {
            "lowest_friction_completed": done[0] if done else None,
            "completed_frictions": done,
            "max_friction_ratio_where_completed": max(ratios) if ratios else None,
            "failed_runs": sum(1 for r in rows if r["error"]),
        }
    return out


def write_stress(out_dir: Path, records: list[dict], summary: dict, meta: dict) -> dict[str, Path]:
    from ..outputs import write_json_atomic

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out_dir / "stress.csv", "json": out_dir / "stress.json", "figure": out_dir / "stress.png"}
    tmp = paths["csv"].with_name(".stress.csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=RECORD_FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(records)
    tmp.replace(paths["csv"])
    stress_figure(records, paths["figure"])
    write_json_atomic(paths["json"], {"runs": records, "summary": summary, **meta})
    return paths


def stress_figure(records: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, layout="constrained")
    groups = sorted({(r["strategy"], r["solver"], r["push"]) for r in records})
    for s, sv, p in groups:
        rows = sorted((r for r in records if (r["strategy"], r["solver"], r["push"]) == (s, sv, p)),
                      key=lambda r: r["friction"])  # fmt: skip
        mu = [r["friction"] for r in rows]
        label = s + (f" ({sv})" if sv else "") + (f", push {p} N" if p else "")
        a1.plot(mu, [1.0 if r["completed"] else 0.0 for r in rows], "o-", label=label)
        a2.plot(mu, [r["max_slip_speed_mps"] for r in rows], "o-", label=label)
    a1.set_ylabel("completed (1) / not (0)")
    a1.set_yticks([0, 1])
    a2.set_ylabel("max contact slip speed (m/s)")
    a2.set_xlabel("ground friction coefficient μ")
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    a1.set_title("Friction-limit stress test: success and slip against friction")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def records_equal(a: list[dict], b: list[dict]) -> bool:
    """Same outcome fields (the simulation is deterministic)."""
    keys = [k for k in RECORD_FIELDS if k != "error"]
    for x, y in zip(a, b):
        for k in keys:
            u, v = x[k], y[k]
            if isinstance(u, float) and isinstance(v, float):
                if not (u == v or (np.isnan(u) and np.isnan(v))):
                    return False
            elif u != v:
                return False
    return len(a) == len(b)


__all__ = ["RunSpec", "build_specs", "run_one", "run_sweep", "summarise", "write_stress"]
