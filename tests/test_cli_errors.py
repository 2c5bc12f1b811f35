"""The error rule of both command lines (paradyn_jax.cli.common.run_command): a ParadynError
is one line ``PROG COMMAND: error: MESSAGE`` and exit status 2; any other exception is a bug
and raises with its traceback. Also the refusals of :func:`paradyn_jax.io.atomic_path`."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

import paradyn_jax as pj
from fit.cli import main as fit_main
from paradyn_jax.cli import main as paradyn_main
from paradyn_jax.errors import ConfigError, ParadynError
from paradyn_jax.io import atomic_path
from paradyn_jax.presets import personnel_config


@pytest.fixture
def config_path(tmp_path):
    path = tmp_path / "system.json"
    path.write_text(json.dumps(personnel_config()))
    return str(path)


# (label, how to run it, what to break: (object, attribute)). Each command loads its
# configuration first (the fit, its drop tests), so the breakage is the first thing it meets.
COMMANDS = {
    "paradyn simulate": (lambda cfg, out: paradyn_main(["simulate", cfg, "--t1", "1",
                                                         "--out", out + ".h5"]),
                         (pj, "load_system")),
    "paradyn assess": (lambda cfg, out: paradyn_main(["assess", cfg, "--t1", "5"]),
                       (pj, "load_system")),
    "paradyn-fit synth": (lambda cfg, out: fit_main(["synth", cfg, "--out", out + ".h5"]),
                          (pj, "load_system")),
    "paradyn-fit": (lambda cfg, out: fit_main([out + ".h5", "--free", "mu11"]),
                    ("fit.fit_command", "run_fit")),
}


def _break(monkeypatch, target, error):
    def broken(*args, **kwargs):
        raise error

    obj, name = target
    monkeypatch.setattr(obj if not isinstance(obj, str) else __import__(obj, fromlist=["_"]),
                        name, broken)


@pytest.mark.parametrize("label", COMMANDS)
@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyError("boom"),
                                   ValueError("a plain ValueError is a bug too")],
                         ids=["RuntimeError", "KeyError", "ValueError"])
def test_an_internal_error_shows_its_traceback(label, error, monkeypatch, config_path,
                                               tmp_path, capsys):
    run, target = COMMANDS[label]
    _break(monkeypatch, target, error)
    with pytest.raises(type(error)) as info:
        run(config_path, str(tmp_path / "out"))
    assert info.value is error
    assert "error:" not in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [tmp_path / "system.json"]


@pytest.mark.parametrize("label", COMMANDS)
def test_bad_input_is_one_line_and_status_2(label, monkeypatch, config_path, tmp_path,
                                            capsys):
    run, target = COMMANDS[label]
    _break(monkeypatch, target, ConfigError("x.json: bodies[0].z: a bad value\nsecond line"))
    assert run(config_path, str(tmp_path / "out")) == 2
    captured = capsys.readouterr()
    assert captured.err == f"{label}: error: x.json: bodies[0].z: a bad value second line\n"
    assert list(tmp_path.iterdir()) == [tmp_path / "system.json"]


@pytest.mark.parametrize("content, message", [
    (None, "cannot read configuration"),
    ("{not json", "not valid JSON"),
    (json.dumps({**personnel_config(), "environment": {"g": 1e308}}),
     "environment.g: the weight m g is not finite"),
], ids=["missing", "invalid JSON", "bad value"])
def test_a_bad_configuration_file(content, message, tmp_path, capsys):
    path = tmp_path / "bad.json"
    if content is not None:
        path.write_text(content)
    out = tmp_path / "o.h5"
    assert paradyn_main(["simulate", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"paradyn simulate: error: {path}: ") and message in err
    assert err.count("\n") == 1 and not out.exists()


def _script(name):
    path = pathlib.Path(sys.executable).parent / name
    if not path.exists():
        pytest.skip(f"console script {name} is not installed beside {sys.executable}")
    return str(path)


@pytest.mark.parametrize("script, args, message", [
    ("paradyn", ["simulate", "BAD.json", "--out", "o.h5"],
     "paradyn simulate: error: BAD.json: bodies[0].mass, bodies[0].z: the first mass moment"),
    ("paradyn-fit", ["synth", "missing.json", "--out", "d.h5"],
     "paradyn-fit synth: error: missing.json: cannot read configuration"),
], ids=["paradyn simulate", "paradyn-fit synth"])
def test_the_console_scripts(script, args, message, tmp_path):
    cfg = personnel_config()
    cfg["bodies"][0]["z"] = 1e308
    (tmp_path / "BAD.json").write_text(json.dumps(cfg))
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([_script(script), *args], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(message) and done.stderr.count("\n") == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["BAD.json"]


# -- atomic_path ---------------------------------------------------------------------------

def test_atomic_path_refuses_a_missing_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ParadynError, match=r"^out/x\.h5: cannot write: folder out does not "
                                           r"exist$"):
        with atomic_path("out/x.h5"):
            pass
    (tmp_path / "afile").write_text("")
    with pytest.raises(ParadynError, match=r"^afile/x\.h5: cannot write: folder afile is not "
                                           r"a folder$"):
        with atomic_path("afile/x.h5"):
            pass


def test_atomic_path_refuses_a_failed_rename_and_cleans_up(tmp_path):
    (tmp_path / "adir").mkdir()
    target = tmp_path / "adir"
    with pytest.raises(ParadynError, match=rf"^{target}: cannot write: "):
        with atomic_path(target) as tmp:
            pathlib.Path(tmp).write_text("x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir"]


def test_atomic_path_refuses_an_unwritable_folder(tmp_path, monkeypatch):
    import tempfile

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(ParadynError, match=r"x\.csv: cannot write: cannot create a temporary "
                                           r"file in .*: Permission denied$"):
        with atomic_path(tmp_path / "x.csv"):
            pass


def test_atomic_path_lets_the_body_s_errors_through(tmp_path):
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(tmp_path / "x.csv") as tmp:
            pathlib.Path(tmp).write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with atomic_path(tmp_path / "x.csv") as tmp:
        pathlib.Path(tmp).write_text("whole")
    assert (tmp_path / "x.csv").read_text() == "whole"
    assert list(tmp_path.iterdir()) == [tmp_path / "x.csv"]
