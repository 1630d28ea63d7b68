"""The installable package (issue #14): the wheel holds every module and template, and
the wheel installed on its own, run outside the checkout, does the lab workflow."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fcls_cli"
TEMPLATES = ROOT / "templates"
SAMPLES = ROOT / "sample_data"
# Not copied into the build tree (in-tree builds write build/ and *.egg-info).
SKIP = shutil.ignore_patterns(".git", ".venv", "build", "dist", "out", "*.egg-info", "__pycache__",
                              ".pytest_cache", ".ruff_cache", ".hypothesis", "sample_data")


def run(args, **kwargs):
    """Run a command; on a non-zero exit, fail with its output."""
    args = [str(a) for a in args]
    p = subprocess.run(args, capture_output=True, text=True, timeout=900, **kwargs)
    assert p.returncode == 0, (f"{' '.join(args)} exited {p.returncode}\n"
                               f"--- stdout\n{p.stdout[-4000:]}\n--- stderr\n{p.stderr[-4000:]}")
    return p


def test_every_package_is_listed():
    """pyproject's explicit package list names every directory of modules under fcls_cli/
    (a forgotten one would be missing from the wheel), and maps the templates in."""
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in PACKAGE.rglob("*.py")}
    listed = set(setuptools["packages"])
    assert found <= listed, f"add to [tool.setuptools] packages in pyproject.toml: {found - listed}"
    assert listed - found == {"fcls_cli.templates"}
    assert setuptools["package-dir"] == {"fcls_cli.templates": "templates"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """The wheel, built offline with this interpreter's setuptools from a copy of the checkout."""
    try:
        major = int(version("setuptools").split(".")[0])
    except PackageNotFoundError:
        major = 0
    if major < 77:
        pytest.fail("building the wheel needs setuptools>=77 in this environment "
                    "(the dev extra has it: `make venv`)")
    tmp = tmp_path_factory.mktemp("wheel")
    shutil.copytree(ROOT, tmp / "src", ignore=SKIP)
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
         "-q", "-w", tmp / "dist", tmp / "src"])
    (whl,) = (tmp / "dist").glob("fcls-*.whl")
    return whl


@pytest.mark.slow
def test_wheel_holds_every_module_and_template(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {p.relative_to(ROOT).as_posix() for p in PACKAGE.rglob("*.py")}
    templates = {f"fcls_cli/templates/{p.name}" for p in TEMPLATES.glob("*.j2")}
    assert len(templates) >= 2
    assert not (modules | templates) - names, f"missing from {wheel.name}"
    assert {n.split("/")[0] for n in names} == {"fcls_cli", wheel.name.split("-py3")[0]
                                                + ".dist-info"}
    entry_points = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "fcls = fcls_cli.launch:entry" in zipfile.ZipFile(wheel).read(entry_points).decode()


@pytest.mark.slow
def test_installed_wheel_runs_the_workflow(wheel, tmp_path):
    """Install the wheel alone into a new venv, its dependencies made importable from this
    environment, and run simulate, identify, compensate and report away from the checkout."""
    env_dir = tmp_path / "env"
    run([sys.executable, "-m", "venv", "--without-pip", env_dir])
    py = env_dir / "bin" / "python"
    # without PYTHONPATH: a checkout on it (its fcls.egg-info) reads as "already installed"
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    run([sys.executable, "-m", "pip", "--python", py, "install", "-q", "--no-deps", "--no-index",
         wheel], env=clean)
    site = Path(run([py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                    cwd=tmp_path).stdout.strip())
    # A .pth line only appends a directory to sys.path: the .pth files in it (the checkout's
    # editable-install hook among them) do not run, so fcls_cli comes from the wheel alone.
    deps = dict.fromkeys([sysconfig.get_path("purelib"), sysconfig.get_path("platlib")])
    (site / "zz_fcls_test_deps.pth").write_text("".join(f"{d}\n" for d in deps))

    env = {k: v for k, v in os.environ.items()
           if k not in ("FCLS_NUMBA_CACHE_DIR", "NUMBA_CACHE_DIR", "PYTHONPATH", "PYTHONHOME")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")  # numba's cache: a fresh, writable place
    work = tmp_path / "work"
    work.mkdir()

    where = run([py, "-c", "import sys, fcls_cli, fcls_cli.report.render as r; "
                 "print(fcls_cli.__file__); print(r.TEMPLATES); print(*sys.path, sep='\\n')"],
                cwd=work, env=env).stdout.splitlines()
    package, templates, path = Path(where[0]), Path(where[1]), where[2:]
    assert package.is_relative_to(site) and not package.is_relative_to(ROOT)
    assert templates == site / "fcls_cli" / "templates"
    assert not any(p and Path(p).resolve() == ROOT for p in path)

    fcls = env_dir / "bin" / "fcls"
    run([fcls, "simulate", "--duration", "2", "-o", "run.h5"], cwd=work, env=env)
    logs = sorted(SAMPLES.glob("ident_*.h5"))
    assert logs
    for log in [*logs, SAMPLES / "rig_turnaround.h5"]:
        shutil.copy(log, work)
    run([fcls, "identify", *[p.name for p in logs], "-o", "params.toml",
         "--report", "identify.html"], cwd=work, env=env)
    run([fcls, "compensate", "rig_turnaround.h5", "--params", "params.toml", "-o", "replay",
         "--compensator", "coulomb", "--train-periods", "2"], cwd=work, env=env)
    run([fcls, "report", "replay", "run.h5", "-o", "report.html"], cwd=work, env=env)
    for out in ("run.h5", "params.toml", "identify.html", "report.html"):
        assert (work / out).stat().st_size > 0, out
    assert "<html" in (work / "report.html").read_text().lower()

    # numba cached the compiled kernels under XDG_CACHE_HOME/fcls, not beside the package.
    assert list((tmp_path / "cache" / "fcls").glob("numba-*/**/*.nbi"))
    assert not list(env_dir.rglob("*.nbi"))
