"""softac as an installed package: the wheel's contents, a non-editable install run from outside the repository,
and ``extends:`` paths read beside the file that names them."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from softac import cli
from softac.config import EXPERIMENTS_DIR, ConfigError, load_config, preset_paths, replace

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel `pip wheel .` builds, offline, with the suite's own setuptools.

    Built from a copy of the sources so the build folder and egg-info land in tmp, not in a working tree
    others may be building or testing in at the same time.
    """
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, src / name)
    shutil.copytree(ROOT / "src", src / "src", ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                        "-w", str(tmp / "dist"), str(src)], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    (built,) = (tmp / "dist").glob("softac-*.whl")
    return built


def test_wheel_holds_every_preset_the_typing_marker_and_the_license(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        (metadata,) = [n for n in names if n.endswith(".dist-info/METADATA")]
        meta = z.read(metadata).decode()
        license_text = z.read(metadata.replace("METADATA", "licenses/LICENSE")).decode()
    presets = {f"softac/presets/{p.name}" for p in preset_paths().values()}
    assert len(presets) >= 30 and presets <= names, sorted(presets - names)
    assert "softac/py.typed" in names
    assert "License-Expression: MIT" in meta.splitlines() and "License-File: LICENSE" in meta.splitlines()
    assert license_text == (ROOT / "LICENSE").read_text() and license_text.startswith("MIT License")


def test_installed_wheel_lists_presets_and_trains_outside_the_repository(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py, exe = venv / "bin" / "python", venv / "bin" / "softac"
    p = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-index",
                        str(wheel)], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    # The suite's dependencies (torch, gymnasium, ...) without reinstalling them: a .pth line is appended to
    # sys.path after the venv's own site-packages, and the .pth files in that folder (the editable softac's
    # link to src/) are not read, so the only softac the fresh venv can import is the wheel's.
    deps = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    (site / "suite-dependencies.pth").write_text("".join(f"{d}\n" for d in deps))

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["OMP_NUM_THREADS"] = "1"

    def run(*args):
        return subprocess.run([str(a) for a in args], cwd=elsewhere, env=env, capture_output=True, text=True)

    p = run(py, "-c", "import json, softac, softac.config as C; "
                      "print(json.dumps([softac.__file__, str(C.EXPERIMENTS_DIR), sorted(C.preset_paths())]))")
    assert p.returncode == 0, p.stderr
    module, presets_dir, names = json.loads(p.stdout)
    assert Path(module).resolve() == (site / "softac" / "__init__.py").resolve()
    assert Path(presets_dir).resolve() == (site / "softac" / "presets").resolve()
    assert names == sorted(preset_paths())

    p = run(exe, "presets")
    assert p.returncode == 0, p.stderr
    listed = [line.split()[0] for line in p.stdout.splitlines() if line.strip()]
    sweeps = sorted(p.stem for p in (EXPERIMENTS_DIR / "sweeps").glob("*.yaml"))  # the wheel has the sweeps too
    assert sweeps and listed == [*preset_paths(), *sweeps] and "(broken:" not in p.stdout

    p = run(exe, "train", "pendulum", "run.total_steps=300", "algo.learning_starts=100", "run.eval_every=300",
            "run.eval_episodes=1", "algo.compile=off", "run.progress=false", "--run-dir", elsewhere / "run")
    assert p.returncode == 0, p.stdout + p.stderr
    assert (elsewhere / "run" / "checkpoint.pt").is_file() and "final eval: return" in p.stdout


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_extends_reads_a_yaml_beside_the_file_that_names_it(tmp_path, monkeypatch):
    configs = tmp_path / "configs"
    _write(configs / "base.yaml", "extends: pendulum\nalgo:\n  batch_size: 64\n")
    child = _write(configs / "sub" / "child.yaml", "extends: ../base.yaml\nrun:\n  seed: 7\n")
    dotted = _write(configs / "dotted.yml", "extends: ./base.yaml\nalgo:\n  batch_size: 32\n")
    bare = _write(configs / "bare.yaml", "extends: base.yaml\n")
    pendulum = load_config("pendulum")
    assert (pendulum.algo.batch_size, pendulum.run.seed) != (64, 7)  # else the checks below prove nothing

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # relative bases must not be looked up from here
    assert load_config(str(child)) == replace(pendulum, **{"algo.batch_size": 64, "run.seed": 7})
    assert load_config(str(dotted)) == replace(pendulum, **{"algo.batch_size": 32})
    assert load_config(str(bare)) == replace(pendulum, **{"algo.batch_size": 64})
    monkeypatch.chdir(tmp_path)  # a path given to the command is the working directory's
    assert load_config("configs/sub/child.yaml") == load_config(str(child))


def test_unknown_or_looping_extends_is_one_line_naming_the_file(tmp_path, capsys):
    bad = _write(tmp_path / "bad.yaml", "extends: missing.yaml\n")
    assert cli.main(["train", str(bad), "--run-dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err == (f"error: {bad}: extends: unknown preset or file 'missing.yaml' (no {tmp_path / 'missing.yaml'}): "
                   f"run `softac presets` for the list\n")
    assert not (tmp_path / "run").exists()

    typo = _write(tmp_path / "typo.yaml", "extends: pendulm\n")
    with pytest.raises(ConfigError, match=f"^{typo}: extends: unknown preset or file 'pendulm': "
                                          f"did you mean 'pendulum'\\?"):
        load_config(str(typo))
    _write(tmp_path / "a.yaml", "extends: b.yaml\n")
    b = _write(tmp_path / "b.yaml", "extends: ./a.yaml\n")
    with pytest.raises(ConfigError, match=f"^{b}: 'extends' loops back to './a.yaml'$"):
        load_config(str(tmp_path / "a.yaml"))
    listy = _write(tmp_path / "listy.yaml", "extends: [pendulum]\n")
    with pytest.raises(ConfigError, match=r"extends: expected a preset name or a YAML file, got \['pendulum'\]"):
        load_config(str(listy))
