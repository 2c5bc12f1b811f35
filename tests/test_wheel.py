"""The wheel installs anywhere: ``python -m build`` makes an sdist and, from it, a wheel; the
wheel goes into a fresh virtual environment without the network, and its console scripts
run there.

The fresh environment sees this environment's dependencies (jax, diffrax, h5py, ...)
through one ``.pth`` line naming their folder. A ``.pth`` line only adds a folder to
``sys.path``; the ``.pth`` files inside that folder are not run, so the editable install of
this checkout (a ``.pth`` hook there) stays out, and the package that is imported is the
wheel's (checked by its ``__file__``).
"""

import os
import pathlib
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import venv
import zipfile

import numpy as np
import pytest

pytest.importorskip("build")

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG = ROOT / "examples" / "personnel-flat-circular.json"


def project_version() -> str:
    import tomllib

    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]


def source_copy(dest: pathlib.Path) -> pathlib.Path:
    """The checkout's files (tracked, and untracked ones git does not ignore) copied to
    ``dest``. The build runs there: setuptools writes its ``*.egg-info`` and the sdist's
    staging folder beside ``pyproject.toml``, and those must not appear inside the checkout
    while other tests walk it."""
    proc = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z", "--cached", "--others",
                           "--exclude-standard"], capture_output=True)
    if proc.returncode == 0:
        for name in filter(None, proc.stdout.decode().split("\0")):
            src = ROOT / name
            if src.is_file():
                (dest / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, dest / name)
    else:  # not a git checkout (an unpacked sdist): everything but environments and caches
        shutil.copytree(ROOT, dest, dirs_exist_ok=True, ignore=shutil.ignore_patterns(
            ".*", "__pycache__", "*.egg-info", "build", "dist"))
    return dest


@pytest.fixture(scope="module")
def dist(tmp_path_factory):
    """The sdist and the wheel built from it, by ``python -m build --no-isolation``, from a
    copy of the checkout."""
    out = tmp_path_factory.mktemp("dist")
    src = source_copy(tmp_path_factory.mktemp("source"))
    proc = subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--outdir",
                           str(out), str(src)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (sdist,) = out.glob("paradyn_jax-*.tar.gz")
    (wheel,) = out.glob("paradyn_jax-*.whl")
    return sdist, wheel


@pytest.fixture(scope="module")
def fresh(dist, tmp_path_factory):
    """A new virtual environment with the wheel installed (no index, no dependencies
    fetched) and this environment's site-packages visible behind its own."""
    home = tmp_path_factory.mktemp("fresh")
    env_dir = home / "venv"
    venv.create(env_dir, with_pip=False, symlinks=True)
    python = env_dir / "bin" / "python"
    site = pathlib.Path(subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True).stdout.strip())
    ours = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "dependencies.pth").write_text("".join(f"{p}\n" for p in sorted(ours)))
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install",
                           "--no-deps", "--no-index", "--quiet", str(dist[1])],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PATH"] = f"{env_dir / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return {"dir": env_dir, "bin": env_dir / "bin", "python": python, "env": env,
            "cwd": home}


def run(fresh, *args):
    proc = subprocess.run([str(a) for a in args], cwd=fresh["cwd"], env=fresh["env"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def test_sdist_and_wheel_hold_what_runs_and_what_is_read(dist):
    sdist, wheel = dist
    version = project_version()
    assert wheel.name.startswith(f"paradyn_jax-{version}-py3-none-any")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "paradyn_jax/data/table1.json" in names   # read by `paradyn table1` at run time
    assert {"paradyn_jax/__init__.py", "paradyn_jax/cli/__init__.py", "fit/__init__.py",
            "fit/cli.py"} <= names
    entry_points = zipfile.ZipFile(wheel).read(
        f"paradyn_jax-{version}.dist-info/entry_points.txt").decode()
    assert "paradyn = paradyn_jax.cli:main" in entry_points
    assert "paradyn-fit = fit.cli:main" in entry_points
    assert not any(n.startswith(("tests/", "benchmarks/", "examples/")) for n in names)
    with tarfile.open(sdist) as tar:
        members = {m.name.split("/", 1)[1] for m in tar.getmembers() if "/" in m.name}
    for path in ("README.md", "CHANGELOG.md", "pyproject.toml", "docs/model.md",
                 "docs/interface.md", "tests/conftest.py", "tests/data/vector_field.json",
                 "examples/personnel-flat-circular.json", "data/drops/planar_theta30.h5"):
        assert path in members, path


def test_the_fresh_environment_imports_the_wheel(fresh):
    proc = run(fresh, fresh["python"], "-c",
               "import paradyn_jax, fit; print(paradyn_jax.__file__); print(fit.__file__); "
               "print(paradyn_jax.__version__)")
    pj_file, fit_file, version = proc.stdout.split()
    for path in (pj_file, fit_file):
        assert pathlib.Path(path).is_relative_to(fresh["dir"]), path
    assert version == project_version()


def test_console_scripts_of_the_wheel_run(fresh, tmp_path):
    for script in ("paradyn", "paradyn-fit"):
        assert (fresh["bin"] / script).is_file()
        text = (fresh["bin"] / script).read_text()
        assert text.startswith(f"#!{fresh['python']}"), text.splitlines()[0]
    help_text = run(fresh, fresh["bin"] / "paradyn", "--help").stdout
    for command in ("simulate", "assess", "table1", "stability", "sweep", "demo"):
        assert command in help_text
    fit_help = run(fresh, fresh["bin"] / "paradyn-fit", "--help").stdout
    assert "--free" in fit_help and "--version" in fit_help
    version = run(fresh, fresh["bin"] / "paradyn", "--version").stdout.strip()
    assert version == f"paradyn {project_version()}"   # the one place: pyproject.toml

    out = tmp_path / "descent.csv"
    proc = run(fresh, fresh["bin"] / "paradyn", "simulate", str(CONFIG), "--t1", "3",
               "--theta0", "10", "--out", str(out))
    assert f"wrote {out}: 301 samples over 3 s" in proc.stdout
    header = out.read_text().splitlines()[0].split(",")
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (301, len(header))
    columns = dict(zip(header, data.T))
    t = columns[header[0]]
    assert t[0] == 0.0 and abs(t[-1] - 3.0) < 1e-12
    z = columns["z_D"]   # down is positive: the canopy descends
    assert np.all(np.diff(z) > 0) and 10.0 < z[-1] - z[0] < 40.0
