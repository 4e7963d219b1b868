"""What a non-Python host needs to load this project's FMUs: ``cosim env``.

A pythonfmu 0.7.0 FMU's ``binaries/linux64/<id>.so`` does not link libpython:
it expects the ``Py*`` symbols to be in the process already and starts an
embedded interpreter on the first ``fmi2Instantiate``.  Inside a Python host
(fmpy) that just works; a C/C++ host (fmusim, the FMU Compliance Checker,
OMSimulator, libcosim) fails with ``undefined symbol: _Py_NoneStruct`` unless it
is started with

* ``LD_PRELOAD=<shared libpython of a matching CPython>`` (``LD_LIBRARY_PATH``
  is not enough),
* ``PYTHONHOME=<prefix of that CPython>`` so the interpreter finds its
  standard library (a wrong one kills the host), and
* ``PYTHONPATH=<site-packages>`` so numpy (which every FMU imports) is found.

:func:`host_environment` works this out for the Python it runs under and says
plainly when that Python cannot serve a C host and why (a static build without
``libpython3.X.so``, a platform other than Linux, a glibc older than
pythonfmu's binary needs).  ``cosim env`` prints it as shell ``export`` lines;
``cosim env -- TOOL ARGS`` runs TOOL with that environment and exits with its
status.  See ``docs/interop.md`` for the measurements behind each rule.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import shlex
import subprocess
import sys
import sysconfig
from dataclasses import dataclass, field
from pathlib import Path

from .commands import HelpFormatter

__all__ = [
    "HostEnvironment",
    "find_shared_libpython",
    "host_environment",
    "shell_exports",
    "run_with_environment",
    "register",
]

#: pythonfmu 0.7.0's linux64 binary needs glibc >= 2.32 (and GLIBCXX_3.4.30).
_MIN_GLIBC = (2, 32)
_GLIBCXX = b"GLIBCXX_3.4.30"


@dataclass
class HostEnvironment:
    """The environment a non-Python host needs, for one CPython.

    Attributes
    ----------
    libpython : Path or None
        The shared libpython to preload; None if none was found.
    pythonhome : Path
        The prefix of the CPython that libpython belongs to.
    pythonpath : list of Path
        Folders to put on ``PYTHONPATH`` (this environment's site-packages).
    problems : list of str
        Why this Python cannot serve a C host (empty: it can).
    notes : list of str
        Remarks that do not prevent use (e.g. a system libpython is used).
    """

    libpython: Path | None
    pythonhome: Path
    pythonpath: list[Path] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def usable(self) -> bool:
        """True when a C host can load the FMUs with this environment."""
        return not self.problems

    def variables(self) -> dict[str, str]:
        """The environment variables to set, as name -> value."""
        values = {"PYTHONHOME": str(self.pythonhome),
                  "PYTHONPATH": os.pathsep.join(str(p) for p in self.pythonpath)}
        if self.libpython is not None:
            values["LD_PRELOAD"] = str(self.libpython)
        return values

    def apply(self, base: dict[str, str] | None = None) -> dict[str, str]:
        """Return a copy of ``base`` (None: ``os.environ``) with the variables set.

        An existing ``LD_PRELOAD`` is kept after libpython; an existing
        ``PYTHONPATH`` after this environment's folders.
        """
        env = dict(os.environ if base is None else base)
        for name, value in self.variables().items():
            old = env.get(name)
            sep = " " if name == "LD_PRELOAD" else os.pathsep
            env[name] = value if not old or name == "PYTHONHOME" else value + sep + old
        return env


def _version_tag() -> str:
    return f"{sys.version_info.major}.{sys.version_info.minor}"


def _candidate_names() -> list[str]:
    names = [sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")]
    tag = _version_tag()
    names += [f"libpython{tag}.so.1.0", f"libpython{tag}.so"]
    return [n for i, n in enumerate(names) if n and ".so" in n and n not in names[:i]]


def _own_libpython() -> Path | None:
    """The shared libpython of this very build (pyenv --enable-shared, conda, Debian)."""
    folders = [sysconfig.get_config_var("LIBDIR"), os.path.join(sys.base_prefix, "lib")]
    multiarch = sysconfig.get_config_var("MULTIARCH")
    if multiarch and folders[0]:
        folders.append(os.path.join(folders[0], multiarch))
    for folder in filter(None, folders):
        for name in _candidate_names():
            path = Path(folder) / name
            if path.is_file():
                return path.resolve()
    return None


def _system_libpython() -> tuple[Path, Path] | None:
    """A distribution's libpython of the same minor version, with its prefix."""
    multiarch = sysconfig.get_config_var("MULTIARCH") or f"{platform.machine()}-linux-gnu"
    tag = _version_tag()
    for prefix in (Path("/usr"), Path("/usr/local")):
        for folder in (prefix / "lib" / multiarch, prefix / "lib", prefix / "lib64"):
            path = folder / f"libpython{tag}.so.1.0"
            if path.is_file() and (prefix / "lib" / f"python{tag}" / "os.py").is_file():
                return path.resolve(), prefix
    return None


def find_shared_libpython() -> tuple[Path | None, Path, list[str]]:
    """Find a shared libpython matching this interpreter's major.minor version.

    Returns
    -------
    libpython : Path or None
        This build's own shared library, else a distribution's library of the
        same minor version (e.g. Debian ``libpython3.11``), else None.
    pythonhome : Path
        The prefix whose standard library goes with that library.
    notes : list of str
        How it was found, when it is not this build's own library.
    """
    own = _own_libpython()
    if own is not None:
        return own, Path(sys.base_prefix), []
    system = _system_libpython()
    if system is not None:
        lib, prefix = system
        return lib, prefix, [f"this Python ({sys.executable}) is a static build; using the "
                             f"system's {lib.name} of the same version {_version_tag()} "
                             f"with its standard library under {prefix}"]
    return None, Path(sys.base_prefix), []


def _site_packages() -> list[Path]:
    paths = []
    for key in ("purelib", "platlib"):
        path = Path(sysconfig.get_paths()[key])
        if path.is_dir() and path not in paths:
            paths.append(path)
    return paths


def _static_advice() -> str:
    tag = _version_tag()
    return (f"this Python ({sys.executable}, {platform.python_version()}) is built without a "
            f"shared libpython{tag}.so and no system libpython{tag}.so.1.0 was found: "
            f"install one (Debian/Ubuntu: apt-get install libpython{tag}; pyenv: "
            f"PYTHON_CONFIGURE_OPTS=--enable-shared pyenv install {platform.python_version()}; "
            f"conda ships $CONDA_PREFIX/lib/libpython{tag}.so.1.0)")


def _glibc_problem() -> str | None:
    try:
        text = os.confstr("CS_GNU_LIBC_VERSION") or ""
    except (ValueError, OSError, AttributeError):
        return None
    parts = text.split()[-1].split(".") if text.startswith("glibc") else []
    if len(parts) >= 2 and tuple(int(p) for p in parts[:2]) < _MIN_GLIBC:
        return (f"glibc {text.split()[-1]} is older than {_MIN_GLIBC[0]}.{_MIN_GLIBC[1]}, "
                f"which pythonfmu 0.7.0's linux64 binary needs")
    return None


def _libstdcxx_problem() -> str | None:
    import ctypes.util

    name = ctypes.util.find_library("stdc++")
    candidates = [Path(p) / (name or "libstdc++.so.6")
                  for p in ("/usr/lib/x86_64-linux-gnu", "/usr/lib64", "/usr/lib")]
    for path in candidates:
        if path.is_file():
            return None if _GLIBCXX in path.read_bytes() else (
                f"{path} lacks {_GLIBCXX.decode()} (GCC 12), which pythonfmu 0.7.0's "
                f"linux64 binary needs")
    return None


def _platform_problems() -> list[str]:
    if sys.platform != "linux":
        return [f"platform {sys.platform!r} is not covered: this command knows the Linux "
                f"loader only (on Windows, put the folder of python3.dll on PATH instead)"]
    if sys.implementation.name != "cpython":
        return [f"{sys.implementation.name} is not CPython; pythonfmu embeds CPython"]
    return [p for p in (_glibc_problem(), _libstdcxx_problem()) if p]


def host_environment() -> HostEnvironment:
    """Work out what a C host needs to load the FMUs with this Python."""
    libpython, home, notes = find_shared_libpython()
    env = HostEnvironment(libpython, home, _site_packages(), _platform_problems(), notes)
    if libpython is None:
        env.problems.append(_static_advice())
    if importlib.util.find_spec("numpy") is None:
        env.problems.append(f"numpy is not installed in this environment ({sys.prefix}); "
                            f"every FMU imports it")
    return env


def shell_exports(env: HostEnvironment) -> str:
    """The environment as POSIX shell ``export`` lines, with comments."""
    lines = [f"# for a non-Python host loading the FMUs with {sys.executable} "
             f"({platform.python_version()})"]
    lines += [f"# note: {note}" for note in env.notes]
    if not env.usable:
        lines += [f"# cannot serve a C host: {problem}" for problem in env.problems]
    for name, value in env.variables().items():
        lines.append(f"export {name}={shlex.quote(value)}")
    return "\n".join(lines)


def run_with_environment(command: list[str], env: HostEnvironment) -> int:
    """Run ``command`` with the host environment and return its exit status.

    A tool killed by signal N gives ``128 + N``, as a POSIX shell reports it
    (134 for SIGABRT), not subprocess's ``-N`` (which an exit status would
    wrap to ``256 - N``).

    Raises
    ------
    ValueError
        The tool is not found (bad input: exit 2 like every command).
    """
    try:
        status = subprocess.run(command, env=env.apply(), check=False).returncode
    except FileNotFoundError:
        raise ValueError(f"{command[0]}: command not found") from None
    return 128 - status if status < 0 else status


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------

def register(subparsers) -> None:
    """Add ``cosim env`` to an argparse subparsers object."""
    parser = subparsers.add_parser(
        "env", help="print (or run a tool with) what a non-Python host needs to load the FMUs",
        description="Print the environment a C/C++ FMI host (fmusim, the FMU Compliance "
                    "Checker, OMSimulator, libcosim) needs to load this project's pythonfmu "
                    "FMUs with this Python: LD_PRELOAD of the shared libpython, PYTHONHOME, "
                    "and PYTHONPATH for numpy. With -- TOOL ARGS, run TOOL with it.",
        epilog="examples:\n  eval \"$(cosim env)\"\n"
               "  cosim env -- fmusim --interface-type cs build/fmus/Plant.fmu\n"
               "  cosim env --check",
        formatter_class=HelpFormatter)
    parser.add_argument("--check", action="store_true",
                        help="print nothing; exit 1 if this Python cannot serve a C host")
    parser.add_argument("command", nargs=argparse.REMAINDER,
                        help="-- TOOL ARGS: run TOOL with the environment, exit with its status")
    parser.set_defaults(handler=run_env_command)


def run_env_command(args) -> int:
    """Handler of ``cosim env``: print, check or run; returns the exit status."""
    env = host_environment()
    command = list(args.command or [])
    if command and command[0] == "--":
        command = command[1:]
    if not env.usable and (command or args.check):
        for problem in env.problems:
            print(f"cosim: error: {problem}", file=sys.stderr)
        return 1
    if args.check:
        return 0
    if command:
        return run_with_environment(command, env)
    print(shell_exports(env))
    return 0 if env.usable else 1
