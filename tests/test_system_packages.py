"""`make demo` and `make test` set up everything on a fresh machine: one list of system
packages (system-packages.txt), read by the Makefile's targets and .ci/run through
scripts/system-packages.sh, and the libraries the installed wheels link all come from it."""

import os
import stat
import subprocess
import sys
from pathlib import Path

import open3d

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "system-packages.sh"


def listed(targets=("demo", "test")) -> list[str]:
    rows = [ln.split() for ln in (ROOT / "system-packages.txt").read_text().splitlines()
            if ln.strip() and not ln.startswith("#")]
    return [r[0] for r in rows if r[1] in targets]


def test_the_makefile_and_ci_install_from_the_one_list():
    make = (ROOT / "Makefile").read_text()
    assert "demo: system-packages-demo $(STAMP)" in make
    assert "test: system-packages-test $(STAMP)" in make
    assert "scripts/system-packages.sh demo" in make and "scripts/system-packages.sh test" in make
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci
    for package in listed():          # no second copy of the list
        if package != "make":
            assert package not in ci, package
    assert {"libusb-1.0-0", "libglib2.0-0", "libgl1", "libegl1"} <= set(listed(("demo",)))


def _owner(lib: str) -> str:
    for path in (os.path.realpath(lib), lib):
        r = subprocess.run(["dpkg", "-S", path], capture_output=True, text=True)
        if r.returncode == 0:
            return r.stdout.split(":", 1)[0].strip()
    raise AssertionError(f"no package owns {lib}")


def _base_and_listed_closure(packages) -> set[str]:
    """The listed packages, the base system's (Essential or Priority required/important) and
    everything they depend on."""
    rows = subprocess.run(["dpkg-query", "-W", "-f=${Package} ${Essential} ${Priority}\n"],
                          capture_output=True, text=True, check=True).stdout.split("\n")
    base = [r.split()[0] for r in rows if len(r.split()) == 3 and (
        r.split()[1] == "yes" or r.split()[2] in ("required", "important"))]
    out = subprocess.run(["apt-cache", "depends", "--recurse", "--installed", "--no-recommends",
                          "--no-suggests", "--no-conflicts", "--no-breaks", "--no-replaces",
                          "--no-enhances", *packages, *base],
                         capture_output=True, text=True, check=True).stdout
    return {ln.strip().split(":")[0] for ln in out.splitlines() if not ln.startswith(" ")}


def test_the_wheels_libraries_resolve_to_listed_packages():
    """`ldd` on Open3D's, Drake's and lcm's libraries: nothing is missing, and each system
    library belongs to a package of the list or the base system (a fresh image lacked
    libusb-1.0-0 for Open3D, and a fresh bookworm libglib2.0-0 for Drake and lcm:
    docs/fresh_machine_check.md)."""
    import lcm
    import pydrake

    folder = Path(open3d.__file__).parent
    libs = [folder / "libOpen3D.so.0.20", *folder.glob("pybind*.so"),
            Path(pydrake.__file__).parent / "lib" / "libdrake.so",
            *Path(lcm.__file__).parent.glob("_lcm*.so")]
    assert all(lib.exists() for lib in libs) and len(libs) >= 4, libs
    closure = _base_and_listed_closure(listed(("demo",)))
    for lib in libs:
        out = subprocess.run(["ldd", str(lib)], capture_output=True, text=True,
                             check=True).stdout
        assert "not found" not in out, f"{lib.name}:\n{out}"
        for line in out.splitlines():
            parts = line.split()
            if "=>" in parts and len(parts) > 2 and parts[2].startswith("/") and \
                    not parts[2].startswith(sys.prefix):
                owner = _owner(parts[2])
                assert owner in closure, (f"{lib.name} links {parts[0]} of package {owner}, "
                                          "which system-packages.txt does not bring")


def _shim(folder: Path, name: str, body: str):
    path = folder / name
    path.write_text("#!/bin/sh\n" + body + "\n")
    path.chmod(path.stat().st_mode | stat.S_IEXEC)


def test_without_root_the_script_prints_the_command_and_stops(tmp_path):
    # A machine where nothing is installed and we are not root: dpkg-query and id are shims.
    _shim(tmp_path, "dpkg-query", "echo 'unknown ok not-installed'")
    _shim(tmp_path, "id", "echo 1000")
    # Debian's own python3, which has no ensurepip without python3-venv (`python3 -m venv`
    # fails: the first stop of a fresh bookworm, docs/fresh_machine_check.md).
    _shim(tmp_path, "debian-python3", "exit 1")
    env = dict(os.environ, PATH=f"{tmp_path}:{os.environ['PATH']}", PYTHON="debian-python3")
    r = subprocess.run(["sh", str(SCRIPT), "demo"], capture_output=True, text=True, env=env)
    assert r.returncode == 1
    assert ("sudo apt-get install -y --no-install-recommends " + " ".join(listed(("demo",)))
            in r.stderr), r.stderr
    assert "python3-venv" in listed(("demo",))
    # A Python with ensurepip (pyenv's, python.org's) needs no python3-venv.
    r = subprocess.run(["sh", str(SCRIPT), "demo"], capture_output=True, text=True,
                       env=dict(env, PYTHON=sys.executable))
    assert r.returncode == 1 and "libusb-1.0-0" in r.stderr and "python3-venv" not in r.stderr
    r = subprocess.run(["sh", str(SCRIPT), "test"], capture_output=True, text=True, env=env)
    assert r.returncode == 1 and "ros-core" in r.stderr and "libusb-1.0-0" in r.stderr
    r = subprocess.run(["sh", str(SCRIPT), "bench"], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "'bench'" in r.stderr


def test_with_everything_installed_the_script_does_nothing(tmp_path):
    _shim(tmp_path, "dpkg-query", "echo 'install ok installed'")
    _shim(tmp_path, "apt-get", "echo apt-get must not run >&2; exit 9")
    env = dict(os.environ, PATH=f"{tmp_path}:{os.environ['PATH']}")
    r = subprocess.run(["sh", str(SCRIPT), "test"], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and r.stderr == "", r.stderr
