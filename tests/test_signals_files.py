"""Signals and files: SIGINT and SIGTERM end every command alike (exit 2, nothing published), sweep
workers never outlive their parent, and output files are created like any other file of the user's."""

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lwhr_qp import outputs
from lwhr_qp.cli import main
from lwhr_qp.sim import RunConfig, simulate
from lwhr_qp.terrain import load_course

from .test_hardening import one_line_error, temp_files

CLI = [sys.executable, "-m", "lwhr_qp.cli"]
ENV = {**os.environ, "MUJOCO_GL": "egl"}
# two runs that balance in place for 600 s of simulated time (minutes of wall time each)
LONG_STRESS = ["stress", "--quiet", "--friction", "0.9,1.0", "--strategies", "closed-form", "--course", "flat",
               "--speed", "0", "--duration", "600", "--workers", "2"]  # fmt: skip


def _signal_at_step(monkeypatch, sig, at=40):
    """Deliver ``sig`` to this process at the ``at``-th mj_step (a real signal, mid-run)."""
    import lwhr_qp.sim

    real_step, calls = lwhr_qp.sim.mujoco.mj_step, [0]

    def step(m, d):
        calls[0] += 1
        if calls[0] == at:
            signal.raise_signal(sig)
        real_step(m, d)

    monkeypatch.setattr(lwhr_qp.sim.mujoco, "mj_step", step)


COMMANDS = {
    "compare": (["compare", "--quiet", "--course", "flat", "--strategies", "closed-form,qp", "--duration", "0.3"],
                "compare.json"),
    "bench": (["bench", "--quiet", "--course", "flat", "--duration", "0.3", "--repeats", "1"], "bench.json"),
    "timing": (["timing", "--quiet", "--steps", "5", "--course", "flat"], "timing.json"),
}  # fmt: skip


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_signal_mid_study_publishes_nothing(command, sig, tmp_path, monkeypatch, capsys):
    """The interrupted run is not a result: exit 2, one line, the earlier study's marker untouched."""
    args, marker = COMMANDS[command]
    out = tmp_path / "o"
    out.mkdir()
    (out / marker).write_text('{"old": true}\n')
    _signal_at_step(monkeypatch, sig)
    assert main([*args, "--out", str(out)]) == 2
    one_line_error(capsys.readouterr().err, "interrupted")
    assert sorted(p.name for p in out.iterdir()) == [marker]
    assert (out / marker).read_text() == '{"old": true}\n'


def test_a_signal_in_the_last_timing_study_leaves_the_earlier_one(tmp_path, monkeypatch, capsys):
    """SIGTERM during the second (whole-body QP) study: not a file of the folder has changed."""
    import lwhr_qp.studies.timing as timing

    def interrupted(*a, **k):
        signal.raise_signal(signal.SIGTERM)

    monkeypatch.setattr(timing, "wbc_timing_study", interrupted)
    out = tmp_path / "o"
    out.mkdir()
    (out / "timing.json").write_text("[]\n")
    assert main(["timing", "--quiet", "--steps", "5", "--course", "flat", "--out", str(out)]) == 2
    one_line_error(capsys.readouterr().err, "interrupted")
    assert [p.name for p in out.iterdir()] == ["timing.json"] and (out / "timing.json").read_text() == "[]\n"


def test_a_signal_during_rank_publishes_nothing(tmp_path, monkeypatch, capsys):
    import lwhr_qp.studies.rank as rank

    real = rank.rank_study

    def interrupted(*a, **k):
        report = real(*a, **k)
        signal.raise_signal(signal.SIGTERM)
        return report

    monkeypatch.setattr(rank, "rank_study", interrupted)
    out = tmp_path / "o"
    assert main(["rank", "--quiet", "--samples", "5", "--out", str(out)]) == 2
    one_line_error(capsys.readouterr().err, "interrupted")
    assert not out.exists()


def _children(pid: int) -> list[int]:
    psutil = pytest.importorskip("psutil")
    return [p.pid for p in psutil.Process(pid).children(recursive=True)]


def _alive(pids: list[int]) -> list[int]:
    psutil = pytest.importorskip("psutil")
    out = []
    for k in pids:
        try:
            if psutil.Process(k).status() != psutil.STATUS_ZOMBIE:
                out.append(k)
        except psutil.NoSuchProcess:
            pass
    return out


def _poll(pred, seconds: float) -> bool:
    deadline = time.time() + seconds
    while not pred():
        if time.time() > deadline:
            return False
        time.sleep(0.05)
    return True


def _stress_with_two_workers(out: Path):
    p = subprocess.Popen([*CLI, *LONG_STRESS, "--out", str(out)], stderr=subprocess.PIPE, text=True, env=ENV)
    # imports, the course check and the workers' fork, on a loaded machine; then a moment for their initializer
    assert _poll(lambda: len(_children(p.pid)) >= 2 or p.poll() is not None, 300), "no workers within 300 s"
    assert p.poll() is None, p.stderr.read()
    time.sleep(1.0)
    return p, _children(p.pid)


def _kill_all(pids) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


def test_workers_die_with_a_sigkilled_parent(tmp_path):
    """SIGKILL leaves the parent no clean-up: the workers must go by themselves (runs with minutes left)."""
    pytest.importorskip("psutil")
    p, kids = _stress_with_two_workers(tmp_path / "s")
    try:
        p.kill()
        p.wait(timeout=30)
        assert _poll(lambda: not _alive(kids), 30), f"workers {_alive(kids)} outlived their SIGKILLed parent"
    finally:
        _kill_all([p.pid, *kids])


def test_a_repeated_sigterm_still_exits_2(tmp_path):
    """SIGTERM, then again every 20 ms until the command has exited: whichever phase of its clean-up
    and exit a repeated signal meets (the workers' kill, the interpreter's exit), the exit is 2."""
    pytest.importorskip("psutil")
    out = tmp_path / "s"
    p, kids = _stress_with_two_workers(out)
    try:
        deadline = time.time() + 60
        while p.poll() is None and time.time() < deadline:
            p.send_signal(signal.SIGTERM)
            time.sleep(0.02)
        assert p.wait(timeout=10) == 2  # not 143: a repeated signal is not a death by signal
        one_line_error(p.stderr.read(), "interrupted")
        assert _poll(lambda: not _alive(kids), 30)
        assert not (out / "stress.json").exists()
    finally:
        _kill_all([p.pid, *kids])


# ---------------------------------------------------------------- files
@pytest.fixture(scope="module")
def short_result():
    return simulate(RunConfig(load_course("flat"), duration_s=0.05))


@pytest.fixture
def quick_figures(monkeypatch):
    """The figures as a few bytes (what is staged and renamed matters here, not what matplotlib draws)."""
    import lwhr_qp.plots

    for name in ("fig_orientation", "fig_contacts"):
        monkeypatch.setattr(lwhr_qp.plots, name, lambda logs, path, course: Path(path).write_bytes(b"new png"))


@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_outputs_have_the_umask_mode(mask, tmp_path, short_result, quick_figures):
    old = os.umask(mask)
    try:
        paths = outputs.write_run(tmp_path / "o", short_result, load_course("flat"))
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in paths.values()}
    assert modes == {p.name: 0o666 & ~mask for p in paths.values()}  # 0644 / 0640, not mkstemp's 0600


def test_stale_temp_files_of_this_library_are_reaped(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    stale = [".log.csv.abc_12yz.tmp.csv", ".metrics.json.k2j4l5m6.tmp.json", ".stress.png.00000000.tmp.png",
             ".timing_wbc.md.q1w2e3r4.tmp.md"]  # fmt: skip
    others = [".keep", ".log.csv.short.tmp.csv", "notes.tmp", ".env.abcdefgh.tmp.csv.bak", "log.csv"]
    for name in stale + others:
        (out / name).write_text("x")
    (out / ".x.abcdefgh.tmp").mkdir()  # a folder of that name is not ours
    with outputs.output_folder(out):
        assert sorted(p.name for p in out.iterdir()) == sorted([*others, ".x.abcdefgh.tmp", outputs.LOCK_NAME])
    # one that a running command holds is not touched: a second command cannot take the folder at all
    with outputs.output_folder(out):
        (out / stale[0]).write_text("in use")
        with pytest.raises(outputs.OutputFolderBusy):
            with outputs.output_folder(out):
                pass
        assert (out / stale[0]).read_text() == "in use"


def test_a_failed_command_leaves_no_folder_it_created(tmp_path):
    deep = tmp_path / "a" / "b" / "c"
    with pytest.raises(RuntimeError):
        with outputs.output_folder(deep):
            raise RuntimeError
    assert list(tmp_path.iterdir()) == []  # c, b and a, deepest first
    with pytest.raises(RuntimeError):
        with outputs.output_folder(deep):
            (tmp_path / "a" / "keep").write_text("x")  # made by someone else meanwhile: a, and only a, stays
            raise RuntimeError
    assert [p.name for p in tmp_path.iterdir()] == ["a"] and os.listdir(tmp_path / "a") == ["keep"]


@pytest.mark.parametrize("target", ["dangling", "a file", "a folder"])
def test_a_symlinked_lock_is_refused(target, tmp_path, capsys):
    """Nothing is created, written or removed through the link, outside --out."""
    out, elsewhere = tmp_path / "o", tmp_path / "elsewhere"
    out.mkdir()
    if target == "a file":
        elsewhere.write_text("precious\n")
    elif target == "a folder":
        elsewhere.mkdir()
    (out / outputs.LOCK_NAME).symlink_to(elsewhere)
    assert main(["run", "--quiet", "--course", "flat", "--duration", "0.05", "--out", str(out)]) == 2
    one_line_error(capsys.readouterr().err, outputs.LOCK_NAME)
    assert [p.name for p in out.iterdir()] == [outputs.LOCK_NAME] and (out / outputs.LOCK_NAME).is_symlink()
    if target == "dangling":
        assert not elsewhere.exists()
    elif target == "a file":
        assert elsewhere.read_text() == "precious\n"
    else:
        assert list(elsewhere.iterdir()) == []


def test_the_api_takes_the_folder_lock(tmp_path):
    import lwhr_qp

    out = tmp_path / "o"
    with outputs.output_folder(out):  # what a CLI command holds while it runs
        with pytest.raises(outputs.OutputFolderBusy, match="another lwhr-qp command"):
            lwhr_qp.run(course="flat", duration=0.05, out=out)
        assert sorted(p.name for p in out.iterdir()) == [outputs.LOCK_NAME]
    r = lwhr_qp.run(course="flat", duration=0.05, out=out)
    assert (out / "metrics.json").exists() and r.out == out and not (out / outputs.LOCK_NAME).exists()


def test_a_file_size_limit_names_the_file(tmp_path):
    """``ulimit -f``: the write fails with EFBIG (Python ignores SIGXFSZ); the line names log.csv."""
    out = tmp_path / "o"
    cmd = " ".join([*CLI, "run", "--quiet", "--course", "flat", "--duration", "0.3", "--out", str(out)])
    p = subprocess.run(["bash", "-c", f"ulimit -f 8 && exec {cmd}"], capture_output=True, text=True, env=ENV,
                       timeout=300)  # fmt: skip
    assert p.returncode == 2, p.stderr
    one_line_error(p.stderr, str(out / "log.csv"))
    assert "File too large" in p.stderr
    assert not out.exists()


@pytest.mark.parametrize("stage", ["log.csv", "fig_orientation.png", "metrics.json"])
def test_a_full_disk_names_the_file_being_written(stage, tmp_path, monkeypatch, short_result, request):
    """A ``write`` that fails names no file: the error names the output it stands for, not its temp."""
    if not stage.endswith(".png"):
        request.getfixturevalue("quick_figures")
    real_open = open

    def full_open(path, mode="r", *a, **k):
        fh = real_open(path, mode, *a, **k)
        if "w" in mode and Path(path).name.startswith(f".{stage}."):

            def write(*_):
                raise OSError(errno.ENOSPC, "No space left on device")

            fh.write = write
        return fh

    import builtins

    monkeypatch.setattr(builtins, "open", full_open)
    with pytest.raises(OSError, match="No space") as info:
        outputs.write_run(tmp_path / "o", short_result, load_course("flat"))
    assert info.value.filename == str(tmp_path / "o" / stage)
    assert temp_files(tmp_path / "o") == []


def test_the_journal_append_names_the_journal(tmp_path, monkeypatch):
    from lwhr_qp.studies import stress

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(stress.os, "write", full)
    spec = stress.build_specs("flat", [1.0], [("closed-form", None)], [None])[0]
    with pytest.raises(OSError) as info:
        stress._journal(tmp_path / "records.jsonl", spec, {"error": ""})
    assert info.value.filename == str(tmp_path / "records.jsonl")


def test_json_of_a_sweep_published_last(tmp_path):
    """stress.json, the marker, is renamed into place after the other files, and a stale one goes first."""
    from lwhr_qp.studies.stress import build_specs, write_stress

    from .crashy import fake_run

    recs = [fake_run(s) for s in build_specs("flat", [0.5, 1.0], [("closed-form", None)], [None])]
    (tmp_path / "stress.json").write_text("old")
    calls = []
    real_replace, real_unlink = os.replace, Path.unlink

    def replace(a, b):
        calls.append(("replace", Path(b).name))
        real_replace(a, b)

    def unlink(self, *a, **k):
        if self.name == "stress.json":
            calls.append(("unlink", self.name))
        real_unlink(self, *a, **k)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(outputs.os, "replace", replace)
        mp.setattr(Path, "unlink", unlink)
        write_stress(tmp_path, recs, {}, {})
    assert calls[0] == ("unlink", "stress.json") and calls[-1] == ("replace", "stress.json")
    assert sorted(c[1] for c in calls[1:-1]) == ["stress.csv", "stress.png"]
    assert json.loads((tmp_path / "stress.json").read_text())["runs"] == recs


# ---------------------------------------------------------------- every stage of the atomic write
OLD = {"log.csv": "old log\n", "metrics.json": '{"old": true}\n', "fig_orientation.png": "old",
       "fig_contacts.png": "old"}  # fmt: skip
WRITE_STAGES = [f"{what} {k}" for what in ("mkstemp", "chmod") for k in (1, 2, 3, 4)]
PUBLISH_STAGES = ["unlink marker"] + [f"replace {k}" for k in (1, 2, 3, 4)]


@pytest.mark.parametrize("stage", WRITE_STAGES + PUBLISH_STAGES)
def test_each_stage_of_the_atomic_write(stage, tmp_path, monkeypatch, short_result, quick_figures):
    """An OSError injected at one stage: before publishing begins, the earlier run's files are
    byte-identical; once it has begun, metrics.json (renamed last) is gone; never a temp file."""
    out = tmp_path / "o"
    out.mkdir()
    for name, text in OLD.items():
        (out / name).write_text(text)
    what, _, k = stage.rpartition(" ")
    calls, replaced = [0], []
    real = {"mkstemp": outputs.tempfile.mkstemp, "chmod": outputs.os.fchmod, "replace": outputs.os.replace}

    def fail_at(name):
        def f(*a, **kw):
            calls[0] += 1
            if calls[0] == int(k):
                raise OSError(errno.EIO, f"injected at {stage}")
            if name == "replace":
                replaced.append(Path(a[1]).name)
            return real[name](*a, **kw)

        return f

    if what == "unlink":
        real_unlink = Path.unlink

        def unlink(self, *a, **kw):
            if self.name == "metrics.json" and self.parent == out:
                raise OSError(errno.EIO, f"injected at {stage}")
            return real_unlink(self, *a, **kw)

        monkeypatch.setattr(Path, "unlink", unlink)
    else:
        name = what.split()[0]
        monkeypatch.setattr(
            outputs.tempfile if name == "mkstemp" else outputs.os,
            {"mkstemp": "mkstemp", "chmod": "fchmod", "replace": "replace"}[name],
            fail_at(name),
        )
    with pytest.raises(OSError, match="injected"):
        outputs.write_run(out, short_result, load_course("flat"))
    assert temp_files(out) == []
    now = {p.name: p.read_bytes() for p in out.iterdir()}
    if stage in WRITE_STAGES or stage == "unlink marker":
        assert now == {n: t.encode() for n, t in OLD.items()}
    else:  # publishing had begun: the files renamed so far are new, the rest old, and no marker
        assert "metrics.json" not in now and "metrics.json" not in replaced
        assert len(replaced) == int(k) - 1
        for n in OLD:
            if n != "metrics.json":
                assert (now[n] != OLD[n].encode()) is (n in replaced), n


def test_write_run_renames_metrics_last(tmp_path, monkeypatch, short_result, quick_figures):
    order, real = [], os.replace
    monkeypatch.setattr(outputs.os, "replace", lambda a, b: (order.append(Path(b).name), real(a, b)))
    outputs.write_run(tmp_path / "o", short_result, load_course("flat"))
    assert order[-1] == "metrics.json" and sorted(order) == sorted(OLD)
