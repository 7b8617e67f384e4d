"""The package as a user installs it: ``python -m build`` makes the sdist and, from the sdist,
the wheel (so both must carry the URDF, its xacro and the default scenario); the wheel goes
into a fresh virtual environment outside the checkout, and ``kamambare plan``, ``replay``,
``urdf --check`` and ``scenario --default`` run from another directory.

One install, kept cheap: the fresh environment gets the wheel alone (``--no-deps``) and
sees the dependencies already installed for the tests through a ``.pth`` file (their
directories and their own ``.pth`` hooks, but not the checkout's editable install), so
the test checks what the wheel carries, not PyPI.  ``.ci/run`` does the full install with
the dependencies.  Skipped only when the build backend cannot be had (no network and no
cache): the reason says so.
"""

from __future__ import annotations

import os
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

import kamambare

REPO = Path(kamambare.__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not (REPO / "pyproject.toml").exists(), reason="not run from a checkout")


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["KAMAMBARE_PROGRESS_S"] = "0"
    return env


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("install")
    dist = tmp / "dist"
    p = subprocess.run([sys.executable, "-m", "build", "--outdir", str(dist), str(REPO)],
                       capture_output=True, text=True, timeout=600, env=_clean_env())
    if p.returncode != 0:
        if "No module named build" in p.stderr:
            pytest.skip("cannot build: the 'build' package is not installed (pip install -e '.[test]')")
        if any(s in p.stdout + p.stderr for s in ("Could not find a version", "No matching distribution",
                                                  "Failed to establish a new connection")):
            pytest.skip("cannot build: the build backend (setuptools) cannot be downloaded: "
                        + (p.stdout + p.stderr)[-300:])
        pytest.fail("python -m build failed:\n" + p.stdout[-3000:] + p.stderr[-3000:])
    wheels = list(dist.glob("*.whl"))
    assert len(wheels) == 1 and list(dist.glob("*.tar.gz")), list(dist.iterdir())
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()}
    lines = sorted(deps)
    for d in sorted(deps):  # their own .pth hooks (cmeel's, for Pinocchio), not the editable kamambare's
        for pth in sorted(Path(d).glob("*.pth")):
            if not pth.name.startswith("__editable__") and "kamambare" not in pth.name:
                lines += pth.read_text().splitlines()
    Path(purelib, "kamambare_test_deps.pth").write_text("\n".join(lines) + "\n")
    q = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                        str(wheels[0])], capture_output=True, text=True, timeout=600, env=_clean_env())
    assert q.returncode == 0, q.stderr[-3000:]
    return venv


def _run(venv: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(venv / "bin" / "kamambare"), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=900, env=_clean_env())


def test_the_installed_wheel_plans_from_another_directory(installed, tmp_path):
    where = subprocess.run([str(installed / "bin" / "python"), "-c", "import kamambare; print(kamambare.__file__)"],
                           cwd=tmp_path, capture_output=True, text=True, env=_clean_env())
    assert where.stdout.startswith(str(installed)), where.stdout + where.stderr  # the wheel's, not the checkout's

    s = _run(installed, tmp_path, "scenario", "--default")
    assert s.returncode == 0 and s.stdout == (REPO / "kamambare" / "data" / "default_scenario.toml").read_text()

    # The packaged default, its URDF and drive, without its grid check's 2N plans (the wheel's files are
    # what is tested here; the check itself: test_cli's full plan of the default, and .ci/run's wheel plan)
    line = "grid_check = true"
    assert s.stdout.count(line) == 1
    (tmp_path / "default-no-grid-check.toml").write_text(s.stdout.replace(line, "grid_check = false"))
    p = _run(installed, tmp_path, "plan", "--scenario", "default-no-grid-check.toml", "--out", "out")
    assert p.returncode == 0, p.stderr[-3000:]
    out = tmp_path / "out"
    assert (out / "results.json").exists() and (out / "replay.html").stat().st_size > 10_000
    assert len(list((out / "plots").glob("*.png"))) >= 9
    assert "J moving" in p.stdout and "electrical energy" in p.stdout

    c = _run(installed, tmp_path, "urdf", "--check")
    assert c.returncode == 0, c.stderr
    assert str(installed) in c.stderr  # the installed URDF, checked against the installed xacro

    r = _run(installed, tmp_path, "replay", "out")
    assert r.returncode == 0, r.stderr

    # every subcommand's modules are in the wheel (kamambare.check, `simulate`'s, once was not)
    m = subprocess.run([str(installed / "bin" / "python"), "-c",
                        "import kamambare.check.simulation_report, kamambare.sweep.command"],
                       cwd=tmp_path, capture_output=True, text=True, env=_clean_env())
    assert m.returncode == 0, m.stderr[-2000:]
