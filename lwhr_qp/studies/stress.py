"""Friction-limit stress sweep: the course once per (friction, strategy/solver, push), in parallel.

Runs execute through a ``concurrent.futures`` executor: a process pool on this machine by
default, or a Dask distributed cluster (``dask_address``), whose ``Client.get_executor()``
is the same interface.  A run that raises in a worker is recorded with its error and the
sweep goes on; a worker process that dies takes its pool down, so the runs still pending
on it are recorded as failed and the sweep goes on with a fresh pool.

Each finished record is appended to a journal (``records.jsonl`` in the output folder) as it
completes, so a killed sweep keeps what it finished; ``resume=True`` reuses the journal's
records that have no error and runs only the rest.  An exception in the parent (Ctrl-C, or
SIGTERM, which the CLI turns into one) kills the pool's worker processes before it propagates.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import itertools
import json
import math
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError
from ..terrain import MAX_FRICTION

JOURNAL_NAME = "records.jsonl"
RECORD_FIELDS = (
    "friction", "strategy", "solver", "push", "completed", "fell", "unstable", "max_friction_ratio",
    "max_slip_speed_mps", "avg_com_speed_mps", "fallbacks", "sim_time_s", "error", "task_layer", "landing_slip_mps",
)  # fmt: skip


@dataclass(frozen=True)
class RunSpec:
    """One run.  ``course``: a shipped name, a TOML path or a course dict (``load_course``);
    ``gains``: a gain-set name, or ``{"base": name, field: value, ...}`` (see :func:`spec_gains`)."""

    course: str | dict
    friction: float
    strategy: str
    solver: str | None
    push: tuple[float, float, float] | None
    speed_mps: float = 5.0
    duration_s: float = 10.0
    flight_handling: bool = True  # RunConfig.flight_handling: the paper's maps see the contact estimate
    gains: str | dict | None = None  # None: the task layer's default (lwhr_qp.task_layer.default_gains)
    task_layer: str = "paper"  # RunConfig.task_layer: "paper" or "friction-aware" (lwhr_qp.task_layer)


def spec_gains(gains: str | dict):
    """The :class:`~lwhr_qp.params.Gains` of a spec: a named set, or a named ``base`` with some fields replaced
    (vectors as lists, e.g. ``{"base": "tuned", "kp_o": [60, 60, 60]}``)."""
    from ..controller import gains_by_name

    if isinstance(gains, str):
        return gains_by_name(gains)
    base = gains_by_name(gains.get("base", "tuned"))
    known = {f.name for f in dataclasses.fields(base)}
    over = {k: v for k, v in gains.items() if k != "base"}
    for k in over:
        if k not in known:
            raise InvalidInputError(f"unknown gain {k!r}; the gains are: {', '.join(sorted(known))}")
    return dataclasses.replace(base, **{k: tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else float(v)
                                        for k, v in over.items()})  # fmt: skip


def parse_strategies(text: str) -> list[tuple[str, str | None]]:
    """``"closed-form,qp:proxqp-native,auto,wbc"`` -> [(strategy, solver)]; ``qp`` and ``auto`` alone
    use proxqp-native, ``wbc`` alone its formulation's solver."""
    from ..distribution.solvers import check_solver_name
    from ..strategies import STRATEGIES

    out = []
    for item in [t.strip() for t in text.split(",") if t.strip()]:
        name, colon, solver = item.partition(":")
        if name not in STRATEGIES:
            raise InvalidInputError(f"unknown strategy {name!r} in --strategies; choose from {', '.join(STRATEGIES)}")
        if name == "closed-form":
            if colon:
                raise InvalidInputError(f"--strategies: {item!r}: the closed form (eqs. 19-21) takes no solver")
            entry = (name, None)
        elif name == "wbc" and not solver:
            entry = (name, None)  # the whole-body formulation's solver (formulations/wbc.toml)
        else:
            entry = (name, check_solver_name(solver or "proxqp-native", source="--strategies", key=item))
        if entry in out:  # CHOICE: refused, not run twice nor dropped silently
            raise InvalidInputError(f"--strategies: {item!r} is listed twice (as {':'.join(filter(None, entry))})")
        out.append(entry)
    if not out:
        raise InvalidInputError("--strategies is empty")
    return out


def parse_task_layers(text: str) -> list[str]:
    """``"paper,friction-aware"`` -> the task layers, each checked (:func:`lwhr_qp.task_layer.check_task_layer`)."""
    from ..task_layer import check_task_layer

    out = [check_task_layer(t.strip()) for t in text.split(",") if t.strip()]
    if not out:
        raise InvalidInputError("--task-layer is empty")
    return list(dict.fromkeys(out))


def parse_frictions(text: str) -> list[float]:
    vals = []
    for t in [t.strip() for t in text.split(",") if t.strip()]:
        try:
            v = float(t)
        except ValueError:
            raise InvalidInputError(f"--friction: {t!r} is not a number") from None
        if not (math.isfinite(v) and 0 < v <= MAX_FRICTION):
            raise InvalidInputError(f"--friction: {t!r} must be in (0, {MAX_FRICTION:g}]")
        if v in vals:  # CHOICE: refused, not run twice nor dropped silently
            raise InvalidInputError(f"--friction: {t!r} is listed twice (as {v:g})")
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


def run_one(spec: RunSpec, extra=None) -> dict:
    """Worker entry point: one course run -> one record.  Never raises.

    ``extra``: a picklable ``f(RunResult) -> dict`` whose fields are added to the record (other studies' columns).
    """
    rec = _failed_record(spec, "")
    try:
        from ..sim import RunConfig, simulate
        from ..terrain import Push, load_course

        course = load_course(spec.course).with_friction(spec.friction)
        if spec.push is not None:
            course = course.with_pushes(course.pushes + (Push(t=1.0, force=spec.push, duration=0.1),))
        result = simulate(
            RunConfig(
                course,
                strategy=spec.strategy,
                solver=spec.solver,
                gains=spec.gains if spec.gains is None or isinstance(spec.gains, str) else spec_gains(spec.gains),
                speed_mps=spec.speed_mps,
                duration_s=spec.duration_s,
                flight_handling=spec.flight_handling,
                task_layer=spec.task_layer,
                settle=False,  # sweeps record nothing past the finish: every metric they keep ends there
            )  # fmt: skip
        )
        m = result.metrics
        for k in ("completed", "fell", "unstable", "max_friction_ratio", "max_slip_speed_mps", "avg_com_speed_mps",
                  "fallbacks", "sim_time_s", "landing_slip_mps"):  # fmt: skip
            rec[k] = m[k]
        if extra is not None:
            rec.update(extra(result))
        if m["interrupted"]:
            rec["error"] = "interrupted"  # not a finished run: --resume runs it again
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


def _spec_key(spec: RunSpec) -> str:
    return json.dumps(dataclasses.asdict(spec), sort_keys=True)


def read_journal(path: Path, specs: list[RunSpec]) -> dict[int, dict]:
    """The finished records (no error) of ``specs`` found in the journal at ``path``, by spec index.

    A line cut short by a kill is skipped; so is a record of a spec not in ``specs``.
    """
    index = {_spec_key(s): i for i, s in enumerate(specs)}
    done: dict[int, dict] = {}
    if not Path(path).is_file():
        return done
    for line in Path(path).read_text().splitlines():
        try:
            entry = json.loads(line)
            key, rec = json.dumps(entry["spec"], sort_keys=True), entry["record"]
        except (json.JSONDecodeError, KeyError, TypeError):
            continue
        if key in index and isinstance(rec, dict) and not rec.get("error"):
            done[index[key]] = rec
    return done


def _journal(path: Path | None, spec: RunSpec, rec: dict) -> None:
    if path is None:
        return
    with open(path, "a") as fh:  # one line per record, flushed as it completes
        fh.write(json.dumps({"spec": dataclasses.asdict(spec), "record": rec}) + "\n")


def _kill_workers(ex) -> None:
    """Kill a process pool's workers now (``shutdown`` would wait for the runs in progress)."""
    procs = list((getattr(ex, "_processes", None) or {}).values())
    for p in procs:
        try:
            p.kill()
        except (OSError, AttributeError):
            pass
    for p in procs:
        try:
            p.join(2.0)
        except (OSError, AttributeError, AssertionError):
            pass


def run_sweep(specs: list[RunSpec], workers: int = 2, dask_address: str | None = None, progress: bool = True,
              client=None, runner=None, journal: Path | None = None, resume: bool = False,
              desc: str = "stress sweep") -> list[dict]:  # fmt: skip
    """Run every spec; results in the order of ``specs``.

    ``client``: an existing ``distributed.Client`` (tests pass a ``LocalCluster``'s).
    ``runner``: the picklable worker function, :func:`run_one` by default.
    ``journal``: a ``records.jsonl`` each finished record is appended to; ``resume``: keep the
    records already there (those without an error) and run only the other specs.
    """
    runner = runner or run_one
    if workers < 1:
        raise InvalidInputError(f"--workers {workers}: must be >= 1")
    results: dict[int, dict] = read_journal(journal, specs) if (resume and journal is not None) else {}
    if journal is not None:
        with open(journal, "w") as fh:  # rewrite: the kept records, then the new ones as they finish
            for i in sorted(results):
                fh.write(json.dumps({"spec": dataclasses.asdict(specs[i]), "record": results[i]}) + "\n")
    todo = [i for i in range(len(specs)) if i not in results]
    suspects: list[int] = []
    own_client = None
    if not todo:
        return [results[i] for i in range(len(specs))]
    if client is not None:
        ex = client.get_executor(pure=False)
    else:
        ex, own_client = _executor(workers, dask_address)  # fails fast on an unreachable scheduler
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), initial=len(specs) - len(todo), unit="run", desc=desc)
    futures = {}
    try:
        futures = {ex.submit(runner, specs[i]): i for i in todo}
        for fut in cf.as_completed(futures):
            i = futures[fut]
            try:
                results[i] = fut.result()
            except cf.process.BrokenProcessPool:
                suspects.append(i)  # this run or a neighbour killed the pool: retried alone below
                continue
            except Exception as exc:  # noqa: BLE001 - e.g. a Dask worker killed while running it
                results[i] = _failed_record(specs[i], f"worker died: {type(exc).__name__}: {exc}")
            _journal(journal, specs[i], results[i])
            if bar is not None:
                bar.update(1)
    except BaseException:  # Ctrl-C / SIGTERM / an error here: no worker may outlive the sweep
        if own_client is None and client is None:
            # the pool's manager thread fails every future left (BrokenProcessPool) once its workers
            # are dead; one cancelled here first, CPython 3.11 fails again: InvalidStateError, a
            # traceback from that thread on stderr
            _kill_workers(ex)
        else:
            for fut in futures:
                fut.cancel()
        raise
    finally:
        if own_client is not None:
            own_client.close()
        elif client is None:
            ex.shutdown(wait=True, cancel_futures=True)
    for i in sorted(suspects):  # isolate the run that killed its worker
        solo = cf.ProcessPoolExecutor(max_workers=1)
        try:
            results[i] = solo.submit(runner, specs[i]).result()
        except cf.process.BrokenProcessPool as exc:
            results[i] = _failed_record(specs[i], f"worker process died: {type(exc).__name__}: {exc}")
        except BaseException:
            _kill_workers(solo)
            raise
        finally:
            solo.shutdown(wait=True, cancel_futures=True)
        _journal(journal, specs[i], results[i])
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return [results[i] for i in range(len(specs))]


def _failed_record(spec: RunSpec, error: str) -> dict:
    """A run without a result: its outcome fields are None (empty in ``stress.csv``, null in JSON)."""
    return {
        "friction": spec.friction, "strategy": spec.strategy, "solver": spec.solver or "",
        "push": "" if spec.push is None else ",".join(f"{x:g}" for x in spec.push), "completed": False,
        "fell": False, "unstable": False, "max_friction_ratio": None, "max_slip_speed_mps": None,
        "avg_com_speed_mps": None, "fallbacks": 0, "sim_time_s": 0.0, "error": error,
        "task_layer": spec.task_layer, "landing_slip_mps": None,
    }  # fmt: skip


def build_specs(course: str, frictions, strategies, pushes, task_layers=("paper",), **kw) -> list[RunSpec]:
    return [
        RunSpec(course=course, friction=f, strategy=s, solver=sv, push=p, task_layer=tl, **kw)
        for f, (s, sv), p, tl in itertools.product(frictions, strategies, pushes, task_layers)
    ]


def _group(r: dict) -> tuple:
    """A record's combination: strategy, solver, push, task layer (records written before task layers: paper)."""
    return r["strategy"], r["solver"], r["push"], r.get("task_layer", "paper")


def _label(s: str, sv: str, p: str, tl: str) -> str:
    return s + (f" ({sv})" if sv else "") + (f" push {p}" if p else "") + (f" [{tl}]" if tl != "paper" else "")


def _worst(rows: list[dict], key: str):
    vals = [r[key] for r in rows if r.get(key) is not None]
    return max(vals) if vals else None


def summarise(records: list[dict]) -> dict:
    """Lowest friction each combination (strategy, push, task layer) completes the course at, cone
    respect and slip where it completed (the paper layer's labels are the strategy's alone)."""
    out = {}
    for key in sorted({_group(r) for r in records}):
        rows = [r for r in records if _group(r) == key]
        done_rows = [r for r in rows if r["completed"] and not r["error"]]
        done = sorted(r["friction"] for r in done_rows)
        lowest = [r for r in done_rows if done and r["friction"] == done[0]]
        out[_label(*key)] = {
            "task_layer": key[3],
            "lowest_friction_completed": done[0] if done else None,
            "completed_frictions": done,
            "max_friction_ratio_where_completed": _worst(done_rows, "max_friction_ratio"),
            "max_slip_speed_mps_where_completed": _worst(done_rows, "max_slip_speed_mps"),
            "landing_slip_mps_where_completed": _worst(done_rows, "landing_slip_mps"),
            "at_lowest_friction": {
                k: _worst(lowest, k) for k in ("max_friction_ratio", "max_slip_speed_mps", "landing_slip_mps")
            },
            "failed_runs": sum(1 for r in rows if r["error"]),
        }
    return out


def write_stress(out_dir: Path, records: list[dict], summary: dict, meta: dict) -> dict[str, Path]:
    """``stress.csv``, ``stress.png`` and ``stress.json``, published together (``stress.json`` last)."""
    from ..outputs import Staged, _write_json

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with Staged(out_dir, marker="stress.json") as st:
        with open(st.path("stress.csv"), "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=RECORD_FIELDS, extrasaction="ignore")
            w.writeheader()
            w.writerows(records)  # None (a run without a result) is written as an empty field
        stress_figure(records, st.path("stress.png"))
        _write_json(st.path("stress.json"), {"runs": records, "summary": summary, **meta})
        st.publish()
    return {"csv": out_dir / "stress.csv", "json": out_dir / "stress.json", "figure": out_dir / "stress.png"}


def stress_figure(records: list[dict], path: Path) -> Path:
    from ..plots import plt

    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(8, 9), sharex=True, layout="constrained")
    for key in sorted({_group(r) for r in records}):
        rows = sorted((r for r in records if _group(r) == key), key=lambda r: r["friction"])
        mu = [r["friction"] for r in rows]
        label = _label(*key)
        style = "o-" if key[3] == "paper" else "s--"
        a1.plot(mu, [1.0 if r["completed"] else 0.0 for r in rows], style, label=label)
        slip = [math.nan if r["max_slip_speed_mps"] is None else r["max_slip_speed_mps"] for r in rows]
        a2.plot(mu, slip, style, label=label)
        ratio = [math.nan if r["max_friction_ratio"] is None else r["max_friction_ratio"] for r in rows]
        a3.plot(mu, ratio, style, label=label)
    a1.set_ylabel("completed (1) / not (0)")
    a1.set_yticks([0, 1])
    a2.set_ylabel("max contact slip speed (m/s)")
    a3.set_ylabel("max friction ratio |f_t| / (μ f_n)")
    a3.set_yscale("log")
    a3.axhline(1.0, color="k", lw=0.8)
    a3.set_xlabel("ground friction coefficient μ")
    for a in (a1, a2, a3):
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
            u, v = x.get(k), y.get(k)
            if isinstance(u, float) and isinstance(v, float):
                if not (u == v or (np.isnan(u) and np.isnan(v))):
                    return False
            elif u != v:
                return False
    return len(a) == len(b)


__all__ = [
    "RunSpec", "build_specs", "parse_task_layers", "run_one", "run_sweep", "spec_gains", "summarise", "write_stress",
]  # fmt: skip
