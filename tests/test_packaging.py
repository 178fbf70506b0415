"""The built package: wheel and sdist contents, and the installed wheel working outside the checkout.

``python -m build`` makes an sdist and, from it, a wheel.  Both must carry every file of
``models/`` and ``formulations/`` byte for byte (so installed data cannot drift from the
repository's), and the wheel every module of ``lwhr_qp/``.  The wheel is then installed,
not editable, into a fresh virtual environment and the CLI is run from a temporary folder
outside the repository.  The fresh environment borrows the test environment's installed
dependencies (a ``.pth`` adding its site-packages) instead of downloading them again; the
test checks that ``lwhr_qp`` and its data then come from the fresh environment.
"""

import json
import os
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import pytest

import lwhr_qp

REPO = Path(__file__).resolve().parent.parent
DATA_FOLDERS = ("models", "formulations")

pytestmark = pytest.mark.slow


def _repo_files(folder: str) -> dict[str, bytes]:
    """Every file under a top-level folder of the repository, by path relative to the repository."""
    root = REPO / folder
    return {
        p.relative_to(REPO).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and "__pycache__" not in p.parts
    }


def _run(cmd, cwd, env=None, timeout=300):
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{cmd} failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return r


@pytest.fixture(scope="module")
def dists(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "build", "--outdir", str(out), str(REPO)], cwd=REPO)
    (wheel,) = out.glob("lwhr_qp-*.whl")
    (sdist,) = out.glob("lwhr_qp-*.tar.gz")
    return wheel, sdist


def test_wheel_contents(dists):
    wheel, _ = dists
    assert wheel.name.startswith(f"lwhr_qp-{lwhr_qp.__version__}-")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        data = {n: z.read(n) for n in names if n.startswith("lwhr_qp/_data/")}
        modules = {n: z.read(n) for n in names if n.startswith("lwhr_qp/") and n.endswith(".py")}
    expected = {}
    for folder in DATA_FOLDERS:
        expected.update({f"lwhr_qp/_data/{rel}": b for rel, b in _repo_files(folder).items()})
    for must in ("models/lwhr/lwhr.urdf", "models/lwhr/lwhr.xml", "models/courses/paper.toml",
                 "models/robots/lwhr.toml", "models/robots/lwhr_large.toml",
                 "formulations/torque_limited.toml"):  # fmt: skip
        assert f"lwhr_qp/_data/{must}" in data, must
    assert sorted(data) == sorted(expected), "the wheel's data differs from models/ and formulations/"
    for name, content in expected.items():
        assert data[name] == content, f"{name} in the wheel differs from the repository's"
    repo_modules = {p.relative_to(REPO).as_posix(): p.read_bytes() for p in (REPO / "lwhr_qp").rglob("*.py")}
    missing = sorted(set(repo_modules) - set(modules))
    assert not missing, f"modules missing from the wheel (see setup.py): {missing}"
    assert all(modules[n] == b for n, b in repo_modules.items())
    assert "lwhr_qp/py.typed" in names


def test_sdist_contents(dists):
    _, sdist = dists
    top = sdist.name[: -len(".tar.gz")]
    with tarfile.open(sdist) as t:
        members = {m.name[len(top) + 1 :]: m for m in t.getmembers() if m.isfile()}
        for folder in DATA_FOLDERS:
            for rel, content in _repo_files(folder).items():
                assert rel in members, f"{rel} missing from the sdist"
                assert t.extractfile(members[rel]).read() == content, rel
    for must in ("pyproject.toml", "MANIFEST.in", "CHANGELOG.md", "README.md", "lwhr_qp/resources.py"):
        assert must in members, must


@pytest.fixture(scope="module")
def venv(dists, tmp_path_factory):
    wheel, _ = dists
    root = tmp_path_factory.mktemp("venv")
    env_dir = root / "env"
    _run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], cwd=root)
    py = env_dir / "bin" / "python"
    purelib = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=root)
    site_dir = Path(purelib.stdout.strip())
    ours = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site_dir / "_borrowed_dependencies.pth").write_text(
        "import site; " + "; ".join(f"site.addsitedir({p!r})" for p in sorted(ours)) + "\n"
    )
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q", str(wheel)],
         cwd=root)  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["MUJOCO_GL"] = env.get("MUJOCO_GL", "egl")
    work = tmp_path_factory.mktemp("work")  # outside the repository
    assert REPO not in work.parents
    return env_dir, env, work


def test_installed_package_is_the_wheel(venv):
    env_dir, env, work = venv
    code = (
        "import json, lwhr_qp, lwhr_qp.resources as r; "
        "print(json.dumps([lwhr_qp.__file__, str(r.models_dir()), str(r.formulations_dir())]))"
    )
    paths = json.loads(_run([str(env_dir / "bin" / "python"), "-c", code], cwd=work, env=env).stdout)
    for p in paths:
        assert Path(p).resolve().is_relative_to(env_dir.resolve()), f"{p} is not in the fresh environment"
        assert not Path(p).resolve().is_relative_to(REPO), p
    assert paths[1].endswith("lwhr_qp/_data/models") and paths[2].endswith("lwhr_qp/_data/formulations")
    # the installed data is the repository's, byte for byte
    installed = Path(paths[1]).parent
    for folder in DATA_FOLDERS:
        for rel, content in _repo_files(folder).items():
            assert (installed / rel).read_bytes() == content, rel
    out = _run([str(env_dir / "bin" / "lwhr-qp"), "--version"], cwd=work, env=env).stdout
    assert out.strip() == f"lwhr-qp {lwhr_qp.__version__}"


# The acceptance commands, run at once (they are independent) from folders outside the repository.
COMMANDS = {
    "paper": ["run", "--course", "paper"],
    "qp": ["run", "--strategy", "qp", "--formulation", "torque_limited", "--duration", "1"],
    "rank": ["rank", "--samples", "50"],
    "course": ["run", "--course", "{work}/my_course.toml", "--duration", "1"],
}
MY_COURSE = (
    "[course]\nfriction = 0.8\nlength = 3.0\n"
    '[[course.panel]]\nx = 1.0\nslope_deg = 8.0\nlength = 0.3\nwheels = "left"\n'
)


@pytest.fixture(scope="module")
def commands(venv):
    env_dir, env, work = venv
    (work / "my_course.toml").write_text(MY_COURSE)
    procs = {}
    for name, args in COMMANDS.items():
        cwd = work / name
        cwd.mkdir()
        cmd = [str(env_dir / "bin" / "lwhr-qp"), *(a.format(work=work) for a in args)]
        procs[name] = (cmd, cwd, subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                                  text=True))  # fmt: skip
    done = {}
    for name, (cmd, cwd, proc) in procs.items():
        out, err = proc.communicate(timeout=300)
        done[name] = (cmd, cwd, proc.returncode, out, err)
    return done


def _result(commands, name) -> Path:
    cmd, cwd, code, out, err = commands[name]
    assert code == 0, f"{cmd} failed ({code}):\n{out[-2000:]}\n{err[-4000:]}"
    assert "Traceback" not in err
    return cwd


def _metrics(cwd: Path) -> dict:
    (path,) = cwd.glob("runs/*/metrics.json")  # the default --out, runs/<timestamp>
    return json.loads(path.read_text())


def test_installed_run_paper(commands):
    m = _metrics(_result(commands, "paper"))
    assert m["completed"] and not m["fell"] and m["course"] == "paper"
    assert m["version"] == lwhr_qp.__version__


def test_installed_run_qp_torque_limited(commands):
    m = _metrics(_result(commands, "qp"))
    assert m["strategy"] == "qp" and not m["fell"]
    assert m["sim_time_s"] == pytest.approx(1.0, abs=2e-3)
    assert m["qp_answered_fraction"] > 0.9


def test_installed_rank(commands):
    (path,) = _result(commands, "rank").glob("runs/rank-*/rank.json")
    report = json.loads(path.read_text())
    assert report["samples"] == 50 and report["min_rank"] == report["max_rank"] == 5


def test_installed_run_course_by_path(commands):
    m = _metrics(_result(commands, "course"))
    assert m["course"] == "my_course" and m["friction"] == 0.8 and not m["fell"]
