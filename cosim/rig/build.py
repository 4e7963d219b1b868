"""Build the FMUs of ``fmus/`` reproducibly: ``cosim build``.

The scripts are read from, and the FMUs written to, the folders of
:mod:`prosthesis_rig_cosim.rig.locations` (a checkout's ``fmus/`` and ``build/fmus``, or the
installed package data and the user's cache).

An FMU script is a module ``fmus/prosthesis_rig_<name>.py`` that defines a
subclass of ``prosthesis_rig_fmi.RigSlave`` with a ``MODEL_NAME``.  For each
one, :func:`build_fmu` writes ``<MODEL_NAME>.fmu`` containing

* ``modelDescription.xml`` generated from the class's variable table (units,
  display units, descriptions, variabilities, InitialUnknowns and ModelStructure
  dependencies: see ``prosthesis_rig_fmi.model_description_xml``);
* ``binaries/<platform>/<MODEL_NAME>.so|.dll``: the native library, for linux64
  this project's lean FMI runtime where a C compiler builds it, else
  pythonfmu's own binary (see :mod:`prosthesis_rig_cosim.rig.native_runtime`);
* ``resources/``: the script, the non-FMU modules of ``fmus/`` (the adapter
  base), the whole ``components`` package (with ``components/kernels.py``
  compiled by mypyc for the building Python where a C compiler works, see
  :func:`compile_kernels`), pythonfmu's Python package, the bytecode of all
  these modules for the building Python (checked-hash pycs, see
  :func:`_bytecode_members`),
  ``slavemodule.txt`` (the module pythonfmu imports), ``build_stamp.txt``
  (the runtime compatibility stamp of ``components`` and the adapter base,
  and a word naming the compiled kernels' manifest) and
  ``source_hash.txt`` (everything the FMU was built from, for staleness checks).

:func:`build_all` first compares a stamp of its inputs' content
(:mod:`prosthesis_rig_cosim.rig.stamps`) and only when that differs makes each FMU's members
in memory to compare their hash with the FMU's ``source_hash.txt``.  Native
libraries are stored uncompressed (:mod:`prosthesis_rig_cosim.rig.zipfiles`).

The archive is deterministic: sorted members, fixed time stamps and a GUID
derived from the source hash, so two builds of the same sources are
byte-identical.  No pythonfmu build step runs user code at build time beyond
importing the script to read its class attributes.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.machinery
import importlib.util
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from . import native_runtime, stamps, zipfiles
from .locations import locations
from .zipfiles import write_deterministic_zip

__all__ = [
    "FmuSource",
    "project_root",
    "default_fmu_dir",
    "find_fmu_sources",
    "build_fmu",
    "build_all",
    "compile_bytecode",
    "is_stale",
    "CompiledKernels",
    "compile_kernels",
]

_ADAPTER_MODULE = "prosthesis_rig_fmi"
#: The modules the adapter base imports (bundled from fmus/ whatever the script's folder).
_ADAPTER_HELPERS = ("prosthesis_rig_native_exit", "prosthesis_rig_hot")
_PLATFORM_BINARIES = {"linux64": ".so", "win64": ".dll", "darwin64": ".dylib"}


@dataclass(frozen=True)
class FmuSource:
    """An FMU script and the class it defines."""

    script: Path
    model_name: str
    class_name: str


def project_root() -> Path:
    """The folder above the ``cosim`` package: the checkout's root when running from one."""
    return Path(__file__).resolve().parents[2]


def default_fmu_dir() -> Path:
    """Where built FMUs go by default (``prosthesis_rig_cosim.rig.locations``: build/fmus or the user cache)."""
    return locations().fmu_dir


def _fmus_dir() -> Path:
    return locations().fmu_scripts


def compile_bytecode() -> bool:
    """Write the bytecode caches of the master and the components where missing or stale.

    Python reads a module's ``.pyc`` even where ``PYTHONDONTWRITEBYTECODE`` stops
    it from writing one; without them every process compiles the ~40 modules a
    run imports again (about 35 ms a run on the development machine,
    docs/speed.md).  False where a folder is not writable (nothing else changes).
    """
    import compileall

    folders = (Path(__file__).resolve().parents[1], _components_dir())
    return all([compileall.compile_dir(str(folder), quiet=2) for folder in folders])


def _components_dir() -> Path:
    return locations().components


def _import_script(script: Path):
    """Import an FMU script privately, with ``fmus/`` on sys.path (as inside the FMU).

    The module is registered under a private name so that the build never shares
    module objects with FMUs that pythonfmu later loads into this process.
    """
    name = f"_cosim_build_{script.stem}"
    cached = sys.modules.get(name)
    if cached is not None and getattr(cached, "__file__", None) == str(script):
        return cached
    folder = str(script.parent)
    added = folder not in sys.path
    if added:
        sys.path.insert(0, folder)
    try:
        spec = importlib.util.spec_from_file_location(name, script)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module
    finally:
        if added:
            sys.path.remove(folder)


def _ensure_adapter_importable(folder: Path) -> None:
    """Make ``import prosthesis_rig_fmi`` work for the scripts being imported."""
    if _ADAPTER_MODULE not in sys.modules:
        spec = importlib.util.spec_from_file_location(_ADAPTER_MODULE, folder / f"{_ADAPTER_MODULE}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[_ADAPTER_MODULE] = module
        spec.loader.exec_module(module)


def _is_rig_slave(cls: type) -> bool:
    # by name: an FMU run in this process may have loaded its own copy of the adapter base
    return any(base.__name__ == "RigSlave" and base.__module__ == _ADAPTER_MODULE
               for base in cls.__mro__)


def _slave_class(module):
    found = [obj for obj in vars(module).values()
             if isinstance(obj, type) and _is_rig_slave(obj) and obj.__module__ == module.__name__
             and getattr(obj, "MODEL_NAME", "")]
    if len(found) > 1:
        names = sorted(c.__name__ for c in found)
        raise ValueError(f"{module.__file__}: defines {len(found)} FMU classes {names}; expected one")
    return found[0] if found else None


def find_fmu_sources(folder: Path | None = None) -> list[FmuSource]:
    """List the FMU scripts in ``folder`` (default: this project's ``fmus/``).

    Modules there without a ``RigSlave`` subclass that has a ``MODEL_NAME`` are
    helper modules: they are bundled into every FMU instead.
    """
    folder = Path(folder or _fmus_dir())
    sources = []
    for script in sorted(folder.glob("*.py")):
        if script.name == "__init__.py" or script.stem == _ADAPTER_MODULE:
            continue
        _ensure_adapter_importable(_fmus_dir())
        cls = _slave_class(_import_script(script))
        if cls is not None:
            sources.append(FmuSource(script, cls.MODEL_NAME, cls.__name__))
    return sources


def _helper_modules(folder: Path, fmu_scripts: set[Path]) -> list[Path]:
    return [p for p in sorted(folder.glob("*.py"))
            if p.name != "__init__.py" and p not in fmu_scripts]


def _python_files(package_dir: Path) -> list[Path]:
    return sorted(p for p in package_dir.rglob("*.py") if "__pycache__" not in p.parts)


@functools.lru_cache(maxsize=None)
def _pythonfmu_dir() -> Path:
    """pythonfmu's package folder, found without importing it (its builder is slow to import)."""
    spec = importlib.util.find_spec("pythonfmu")
    if spec is None or not spec.origin:
        raise ModuleNotFoundError("pythonfmu is not installed (pip install pythonfmu)")
    return Path(spec.origin).resolve().parent


def _resource_members(script: Path, helpers: list[Path], components_dir: Path) -> dict[str, bytes]:
    members: dict[str, bytes] = {f"resources/{script.name}": script.read_bytes()}
    for helper in helpers:
        members[f"resources/{helper.name}"] = helper.read_bytes()
    for path in _python_files(components_dir):
        rel = path.relative_to(components_dir).as_posix()
        members[f"resources/{BUNDLED_COMPONENTS}/{rel}"] = path.read_bytes()
    for path in sorted(_pythonfmu_dir().glob("*.py")):
        data = path.read_bytes()
        members[f"resources/pythonfmu/{path.name}"] = (
            bundled_pythonfmu_init(data) if path.name == "__init__.py" else data)
    members["resources/slavemodule.txt"] = script.stem.encode()
    return members


#: The line of pythonfmu's ``__init__.py`` that imports its FMU builder.
_BUILDER_IMPORT = b"from .builder import FmuBuilder\n"
#: What replaces it in an FMU's copy: the same name, imported on first use.
_LAZY_BUILDER = b'''

def __getattr__(name):
    """``FmuBuilder`` on first use: an FMU runs its slave and never builds one."""
    if name == "FmuBuilder":
        from .builder import FmuBuilder
        return FmuBuilder
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
'''


def bundled_pythonfmu_init(original: bytes) -> bytes:
    """pythonfmu's ``__init__.py`` as an FMU carries it: the builder imported lazily.

    An FMU needs pythonfmu's slave side only; the builder pulls in argparse,
    xml.dom.minidom and the packaging code (5 ms at every process's first FMU).
    ``pythonfmu.FmuBuilder`` still works.  A version of pythonfmu whose
    ``__init__.py`` lacks the line is bundled unchanged.
    """
    if original.count(_BUILDER_IMPORT) != 1:
        return original
    return original.replace(_BUILDER_IMPORT, b"") + _LAZY_BUILDER


@dataclass(frozen=True)
class CompiledKernels:
    """The compiled copy of ``components/kernels.py`` for this Python, or why there is none.

    Attributes
    ----------
    members : dict of str to bytes
        File name (in ``components/``) -> content: the mypyc extension modules
        and their manifest; empty when the kernels stay interpreted.
    manifest : Path or None
        The manifest on disk, in a folder that loads as it is
        (``prosthesis_rig_components.kernel_loader.load_kernels``).
    note : str
        '' when compiled, else one line saying why not and how to get the fast build.
    """

    members: dict[str, bytes] = field(default_factory=dict)
    manifest: Path | None = None
    note: str = ""


@dataclass(frozen=True)
class _MypycTarget:
    """A module that the build compiles with mypyc, and where its compiled copy goes."""

    what: str            # for the notes: "kernels"
    source_name: str     # the module's file: "kernels.py"
    package: str         # the package the copy is imported into ('' for a top-level module)
    module: str          # the compiled copy's module name
    manifest: str        # its manifest, beside the source


#: components/kernels.py (components.kernel_loader.COMPILED_MODULE and .MANIFEST)
#: The import name of the components package, installed and inside every FMU's resources.
BUNDLED_COMPONENTS = "prosthesis_rig_components"
_KERNELS = _MypycTarget("kernels", "kernels.py", BUNDLED_COMPONENTS, "kernels_compiled",
                        "kernels_compiled.json")
#: fmus/prosthesis_rig_hot.py (prosthesis_rig_fmi.HOT_COMPILED and .HOT_MANIFEST)
_HOT_PATHS = _MypycTarget("adapter hot paths", "prosthesis_rig_hot.py", "",
                          "prosthesis_rig_hot_compiled", "prosthesis_rig_hot_compiled.json")
_KERNEL_MANIFEST = _KERNELS.manifest
_COMPILED_MEMO: dict[tuple, CompiledKernels] = {}
_REPORTED_NOTES: set[str] = set()


def _manifest_stamp(manifest: bytes | None) -> str:
    from prosthesis_rig_components.kernel_loader import manifest_stamp

    return manifest_stamp(manifest)


def _kernel_cache_dir() -> Path:
    """Where compiled kernels are kept between builds (one folder per source and Python)."""
    return default_fmu_dir().parent / "kernels"


@functools.lru_cache(maxsize=None)
def _compiler_tag() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"mypyc {version('mypy')}"
    except PackageNotFoundError:
        return ""


@functools.lru_cache(maxsize=None)
def _pythonfmu_version() -> str:
    from importlib.metadata import version

    return version("pythonfmu")


def _toolchain() -> str:
    """What a compilation of the kernels depends on besides the source and the Python."""
    return json.dumps([_compiler_tag(), os.environ.get("CC", ""), shutil.which("cc"),
                       shutil.which("gcc")])


def _kernel_folder(source_sha: str, target: _MypycTarget = _KERNELS) -> Path:
    """The cached compilation of `target` with this source hash, for this Python."""
    prefix = "" if target is _KERNELS else f"{target.module}-"
    return (_kernel_cache_dir() / f"{prefix}{source_sha[:16]}-{sys.implementation.cache_tag}"
            / (target.package or "top"))


def _failure_record(folder: Path, toolchain: str) -> Path:
    """Where a failed compilation into ``folder`` with ``toolchain`` is remembered."""
    return folder.parent / f"failed-{hashlib.sha256(toolchain.encode()).hexdigest()[:16]}.txt"


def compile_kernels(components_dir: Path | str | None = None, *, report=None) -> CompiledKernels:
    """Compile ``components/kernels.py`` with mypyc for the running Python (cached).

    mypyc (from the ``mypy`` package, a dependency) turns the typed kernels
    into C unchanged, so the compiled copy computes what the source computes;
    the result is kept under ``build/kernels/<source hash>-<python tag>`` and
    reused while ``kernels.py``, the Python and mypy stay the same; so is a
    failure, while the C compiler found stays the same.

    Parameters
    ----------
    components_dir : path, optional
        The ``components`` package; None means this project's.
    report : callable, optional
        Receives the one-line note when the kernels stay interpreted (once per
        process); None prints it to stderr.

    Returns
    -------
    CompiledKernels
        Empty members and a note when mypy is missing or the C compiler fails
        (e.g. none installed, or ``CC=/bin/false``): the FMUs then run the
        interpreted kernels.
    """
    return _compile_module(_KERNELS, Path(components_dir or _components_dir()), report)


def compile_hot_paths(*, report=None) -> CompiledKernels:
    """Compile the adapter base's hot paths (``fmus/prosthesis_rig_hot.py``) with mypyc.

    As :func:`compile_kernels` (cached likewise, under ``build/kernels``); the
    members go into ``resources/`` beside the source, where
    ``prosthesis_rig_fmi.hot_paths_module`` looks for them.
    """
    return _compile_module(_HOT_PATHS, _fmus_dir(), report)


def _compile_module(target: _MypycTarget, folder: Path, report) -> CompiledKernels:
    data = (folder / target.source_name).read_bytes()
    source_sha = hashlib.sha256(data).hexdigest()
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    key = (target, source_sha, suffix, _compiler_tag(), os.environ.get("CC", ""))
    if key not in _COMPILED_MEMO:
        _COMPILED_MEMO[key] = _cached_or_compiled(target, data, source_sha, suffix)
    result = _COMPILED_MEMO[key]
    if result.note and result.note not in _REPORTED_NOTES:
        _REPORTED_NOTES.add(result.note)
        (report or (lambda line: print(line, file=sys.stderr)))(result.note)
    return result


def _interpreted(target: _MypycTarget, reason: str) -> CompiledKernels:
    return CompiledKernels(note=f"cosim build: the FMUs run the interpreted {target.what} "
                                f"({reason}); for the fast build install a C compiler (e.g. "
                                f"apt-get install gcc) and run `cosim build --force`")


def _cached_or_compiled(target: _MypycTarget, data: bytes, source_sha: str,
                        suffix: str) -> CompiledKernels:
    tag = _compiler_tag()
    if not tag:
        return _interpreted(target, "mypy, which provides mypyc, is not installed")
    folder = _kernel_folder(source_sha, target)
    manifest = folder / target.manifest
    # a failure is remembered for the compiler found, so that each run does not retry it
    failed = _failure_record(folder, _toolchain())
    if not manifest.exists() and failed.exists():
        return _interpreted(target, failed.read_text().strip())
    if not manifest.exists():
        with tempfile.TemporaryDirectory(prefix="cosim-kernels-") as tmp:
            built, reason = _run_mypyc(target, Path(tmp), data, suffix)
            if reason:
                failed.parent.mkdir(parents=True, exist_ok=True)
                failed.write_text(reason + "\n")
                return _interpreted(target, reason)
            written = built[0].parent / target.manifest
            files = {path.name: hashlib.sha256(path.read_bytes()).hexdigest() for path in built}
            written.write_text(json.dumps(
                {"source_sha256": source_sha, "python": sys.implementation.cache_tag,
                 "compiler": tag, "files": files}, indent=1, sort_keys=True) + "\n")
            staged = Path(tmp) / "staged" / folder.name
            staged.mkdir(parents=True)
            for path in built + [written]:
                shutil.copy2(path, staged / path.name)
            (staged / target.source_name).write_bytes(data)  # so that the folder loads as it is
            folder.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.replace(staged, folder)  # atomic: parallel builds never see half a folder
            except OSError:
                if not manifest.exists():
                    raise
    names = json.loads(manifest.read_text())["files"]
    members = {name: (folder / name).read_bytes() for name in sorted(names)}
    members[target.manifest] = manifest.read_bytes()
    return CompiledKernels(members, manifest)


def _run_mypyc(target: _MypycTarget, tmp: Path, data: bytes,
               suffix: str) -> tuple[list[Path], str]:
    """Compile ``data`` as ``target.module`` in ``tmp``; (files, '' or why not)."""
    package = tmp / target.package if target.package else tmp
    if target.package:
        package.mkdir()
        (package / "__init__.py").write_bytes(b"")
    source = package / f"{target.module}.py"
    source.write_bytes(data)
    # the temporary folder must not enter the binaries: same sources, same bytes
    flags = f"{os.environ.get('CFLAGS', '')} -ffile-prefix-map={tmp}=.".strip()
    env = dict(os.environ, CFLAGS=flags)
    try:
        run = subprocess.run([sys.executable, "-m", "mypyc", source.relative_to(tmp).as_posix()],
                             cwd=tmp, env=env, capture_output=True, text=True)
    except OSError as error:
        return [], f"mypyc could not start: {error}"
    built = sorted(package.glob(f"{target.module}*{suffix}"))
    if run.returncode != 0 or not built:
        lines = [line.strip() for line in run.stderr.splitlines() if line.strip()]
        errors = [line for line in lines if line.lower().startswith("error")]
        reason = (errors or lines or [f"exit status {run.returncode}"])[-1][:200]
        return [], f"mypyc failed: {reason}"
    return built, ""


#: Compiles {member name: source} to {member name: checked-hash .pyc} (stdin to stdout, pickled).
#: Marshal format 2 writes no object references, whose choice depends on the
#: reference counts of the compiling process; PYTHONHASHSEED=0 fixes the order of
#: set constants: so the same sources give the same bytes in any process.
_PYC_COMPILER = """
import importlib.util, marshal, pickle, sys
sources, out = pickle.load(sys.stdin.buffer), {}
for name in sorted(sources):
    try:
        code = compile(sources[name], name, "exec", dont_inherit=True)
    except (SyntaxError, ValueError):
        continue  # no bytecode: the import reports the error
    out[name] = (importlib.util.MAGIC_NUMBER + (3).to_bytes(4, "little")
                 + importlib.util.source_hash(sources[name]) + marshal.dumps(code, 2))
pickle.dump(out, sys.stdout.buffer)
"""
_PYC_MEMO: dict[tuple[str, str], bytes | None] = {}


def _bytecode_members(members: dict[str, bytes]) -> dict[str, bytes]:
    """The bytecode of the Python members of ``resources/`` for the building Python.

    ``<folder>/__pycache__/<module>.<cache tag>.pyc`` beside each ``.py``, as
    Python itself writes it, so an FMU does not compile its modules at every
    run (tens of ms).  The files are checked-hash pycs (PEP 552): Python uses
    one only while the source beside it hashes to what it was compiled from,
    and another Python looks for its own tag, so a stale or foreign copy is
    never run: the source is compiled instead, as without them.  Compiled in a
    fresh interpreter (:data:`_PYC_COMPILER`), deterministically, and
    memoised per source in this process.
    """
    tag = sys.implementation.cache_tag
    if tag is None:
        return {}
    sources = {name: data for name, data in members.items()
               if name.startswith("resources/") and name.endswith(".py")}
    keys = {name: (name, hashlib.sha256(data).hexdigest()) for name, data in sources.items()}
    missing = {name: sources[name] for name, key in keys.items() if key not in _PYC_MEMO}
    if missing:
        env = dict(os.environ, PYTHONHASHSEED="0")
        run = subprocess.run([sys.executable, "-S", "-c", _PYC_COMPILER],
                             input=pickle.dumps(missing), capture_output=True, env=env)
        if run.returncode == 0:  # else none this time (the FMU compiles them), and retried
            compiled = pickle.loads(run.stdout)
            for name in missing:
                _PYC_MEMO[keys[name]] = compiled.get(name)
    out = {}
    for name, key in keys.items():
        if _PYC_MEMO.get(key) is not None:
            folder, _, file = name.rpartition("/")
            out[f"{folder}/__pycache__/{file[:-3]}.{tag}.pyc"] = _PYC_MEMO[key]
    return out


def _runtime_cache_dir() -> Path:
    """Where the compiled lean runtime is kept between builds."""
    return default_fmu_dir().parent / "runtime"


def runtime_binary(report=None) -> native_runtime.RuntimeBinary:
    """The linux64 library of the FMUs (:mod:`prosthesis_rig_cosim.rig.native_runtime`).

    `report` receives, once per process, the line saying why pythonfmu's
    binary is used where the lean runtime was asked for (None: stderr).
    """
    binary = native_runtime.runtime_binary(native_runtime.runtime_source(_fmus_dir()),
                                           _runtime_cache_dir())
    note = binary.note and f"cosim build: the FMUs use pythonfmu's native binary ({binary.note})"
    if note and native_runtime.requested_runtime() == "lean" and note not in _REPORTED_NOTES:
        _REPORTED_NOTES.add(note)
        (report or (lambda line: print(line, file=sys.stderr)))(note)
    return binary


def _binary_members(model_name: str) -> dict[str, bytes]:
    binaries = _pythonfmu_dir() / "resources" / "binaries"
    members = {}
    for platform, suffix in _PLATFORM_BINARIES.items():
        for lib in sorted((binaries / platform).glob(f"*{suffix}")):
            members[f"binaries/{platform}/{model_name}{suffix}"] = lib.read_bytes()
    if not members:
        raise RuntimeError(f"pythonfmu ships no native binaries under {binaries}")
    lean = runtime_binary().data
    if lean is not None:
        members[f"binaries/linux64/{model_name}.so"] = lean
    return members


def _hash_members(members: dict[str, bytes]) -> str:
    digest = hashlib.sha256()
    for name in sorted(members):
        digest.update(name.encode() + b"\0" + members[name] + b"\0")
    # the code that makes the members and the one that packs them (compression)
    digest.update(Path(__file__).read_bytes() + Path(zipfiles.__file__).read_bytes())
    return digest.hexdigest()


def _members_for(source: FmuSource, components_dir: Path,
                 scripts: set[Path] | None = None) -> dict[str, bytes]:
    """Every member of the FMU of ``source``; ``scripts``: the FMU scripts of its folder
    (found again when None), which are not bundled as helpers."""
    folder = source.script.parent
    _ensure_adapter_importable(_fmus_dir())
    adapter = sys.modules[_ADAPTER_MODULE]
    # the checkout's file: the module loaded may be an FMU's own copy (prosthesis_rig_bundle)
    adapter_file = (_fmus_dir() / f"{_ADAPTER_MODULE}.py").resolve()
    if scripts is None:
        scripts = {s.script for s in find_fmu_sources(folder)}
    # the adapter base and the modules it imports come from fmus/ whatever the script's folder
    adapter_helpers = [(_fmus_dir() / f"{name}.py").resolve() for name in _ADAPTER_HELPERS]
    helpers = [p for p in _helper_modules(folder, scripts)
               if p.stem not in (_ADAPTER_MODULE, *_ADAPTER_HELPERS)]
    members = _resource_members(source.script, helpers + [adapter_file, *adapter_helpers],
                                components_dir)
    members.update(_bytecode_members(members))
    kernels = compile_kernels(components_dir)
    for name, data in kernels.members.items():
        members[f"resources/{BUNDLED_COMPONENTS}/{name}"] = data
    for name, data in compile_hot_paths().members.items():
        members[f"resources/{name}"] = data
    members.update(_binary_members(source.model_name))
    stamp_files = [str(p) for p in sorted(components_dir.glob("*.py"))] + [str(adapter_file)] \
        + [str(p) for p in adapter_helpers if p.stem == "prosthesis_rig_hot"]
    kernels_word = _manifest_stamp(kernels.members.get(_KERNEL_MANIFEST))
    members[f"resources/{adapter.BUILD_STAMP_FILE}"] = \
        f"{adapter.source_stamp(stamp_files)} {kernels_word}".encode()
    source_hash = _hash_members(members)
    members["resources/source_hash.txt"] = source_hash.encode()
    cls = getattr(_import_script(source.script), source.class_name)
    guid = "{" + str(uuid.UUID(hex=source_hash[:32])) + "}"
    tool = f"prosthesis-rig-cosim build (pythonfmu {_pythonfmu_version()})"
    members["modelDescription.xml"] = adapter.model_description_xml(cls, guid, tool)
    return members


def _read_member(path: Path, name: str) -> bytes | None:
    try:
        with zipfile.ZipFile(path) as archive:
            return archive.read(name)
    except (OSError, KeyError, zipfile.BadZipFile):
        return None


def is_stale(source: FmuSource, dest_dir: Path | None = None) -> bool:
    """True if the FMU of ``source`` is missing or was built from other sources."""
    dest = Path(dest_dir or default_fmu_dir()) / f"{source.model_name}.fmu"
    return not _is_current(dest, _members_for(source, _components_dir()))


def _is_current(path: Path, members: dict[str, bytes]) -> bool:
    """True if the FMU at ``path`` was built from exactly ``members``."""
    return _read_member(path, "resources/source_hash.txt") == members["resources/source_hash.txt"]


def build_fmu(script: Path | str, dest_dir: Path | str | None = None,
              components_dir: Path | str | None = None) -> Path:
    """Build the FMU defined by ``script`` into ``dest_dir``.

    Parameters
    ----------
    script : path
        An FMU script (see the module docstring).  Its folder must contain
        ``prosthesis_rig_fmi.py`` or that module must be importable.
    dest_dir : path, optional
        Output folder; None means :func:`default_fmu_dir`.
    components_dir : path, optional
        The ``components`` package to bundle; None means this project's.

    Returns
    -------
    Path
        The written ``<MODEL_NAME>.fmu``.
    """
    script = Path(script).resolve()
    _ensure_adapter_importable(_fmus_dir())
    cls = _slave_class(_import_script(script))
    if cls is None:
        raise ValueError(f"{script}: defines no RigSlave subclass with a MODEL_NAME")
    source = FmuSource(script, cls.MODEL_NAME, cls.__name__)
    dest = Path(dest_dir or default_fmu_dir())
    dest.mkdir(parents=True, exist_ok=True)
    members = _members_for(source, Path(components_dir or _components_dir()))
    path = dest / f"{source.model_name}.fmu"
    write_deterministic_zip(path, members)
    return path


def _compilation_state(target: _MypycTarget, folder: Path, toolchain: str) -> list | None:
    """Where `target`'s compiled copy is cached, whether it is, and whether its failure is."""
    source = folder / target.source_name
    if not source.is_file():
        return None
    cached = _kernel_folder(hashlib.sha256(source.read_bytes()).hexdigest(), target)
    return [str(cached), (cached / target.manifest).is_file(),
            _failure_record(cached, toolchain).is_file()]


def _build_inputs(dest: Path) -> str:
    """The digest of everything :func:`build_all` into ``dest`` reads (:mod:`prosthesis_rig_cosim.rig.stamps`).

    The content of the FMU scripts and helpers of ``fmus/``, of the whole
    ``components`` package, of pythonfmu's Python files and native binaries and
    of this build's own modules; and the environment: the Python, the toolchain
    the kernels are compiled with, whether their compilation is cached (or its
    failure remembered), and the folders involved.
    """
    toolchain = _toolchain()
    binaries = _pythonfmu_dir() / "resources" / "binaries"
    runtime = native_runtime.runtime_files(native_runtime.runtime_source(_fmus_dir()).parent)
    files = (sorted(_fmus_dir().glob("*.py")) + _python_files(_components_dir()) + runtime
             + sorted(_pythonfmu_dir().glob("*.py"))
             + sorted(p for p in binaries.rglob("*") if p.is_file())
             + [Path(__file__), Path(zipfiles.__file__)])
    environment = {
        "python": [sys.version, sys.implementation.cache_tag,
                   importlib.machinery.EXTENSION_SUFFIXES[0]],
        "toolchain": toolchain,
        "runtime": [native_runtime.requested_runtime(), native_runtime.toolchain(),
                    str(_runtime_cache_dir())],
        "kernels": _compilation_state(_KERNELS, _components_dir(), toolchain),
        "hot paths": _compilation_state(_HOT_PATHS, _fmus_dir(), toolchain),
        "folders": [str(_fmus_dir().resolve()), str(_components_dir().resolve()),
                    str(dest.resolve())],
    }
    return stamps.inputs_digest(files, environment)


def build_all(dest_dir: Path | str | None = None, *, force: bool = False,
              report=print) -> list[Path]:
    """Build every FMU of ``fmus/`` that is missing or stale (all if ``force``).

    The up-to-date check is a stamp (:mod:`prosthesis_rig_cosim.rig.stamps`): when the
    build's inputs are byte for byte those of the last build or check into
    ``dest_dir`` and its FMUs are the files that build left, nothing is read
    from them; otherwise each FMU's members are made in memory and compared
    with the FMU's source hash, and the stale ones rewritten.

    Returns the paths of all FMUs (built or already up to date).
    """
    dest = Path(dest_dir or default_fmu_dir())
    dest.mkdir(parents=True, exist_ok=True)
    stamp = stamps.stamp_path("fmus", dest)
    inputs = _build_inputs(dest)  # before anything is read: an edit during the build is seen
    if not force:
        current = stamps.stamped_outputs(stamp, inputs)
        if current is not None:
            return current
    sources = find_fmu_sources()
    scripts = {s.script for s in sources}
    built = []
    for source in sources:
        path = dest / f"{source.model_name}.fmu"
        members = _members_for(source, _components_dir(), scripts)  # once: check and write
        if force or not _is_current(path, members):
            write_deterministic_zip(path, members)
            if report:
                report(f"built {path}")
        built.append((path, stamps.file_state(path)))
    stamps.write_stamp(stamp, inputs, built)
    return [path for path, _ in built]
