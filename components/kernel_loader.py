"""Which copy of :mod:`components.kernels` runs: the compiled one when it loads, else the source.

``cosim build`` compiles ``kernels.py`` with mypyc, for the Python that builds,
into extension modules named ``kernels_compiled*`` beside it, and writes
:data:`MANIFEST` listing them with the SHA-256 of the source they were compiled
from and of each file. At import this module loads the compiled copy only if

* the manifest's source hash is that of the ``kernels.py`` beside it,
* a file for this interpreter's extension suffix is listed (else the build was
  for another Python version),
* that file is there with the recorded hash (else it is missing or damaged:
  a damaged binary is never handed to the dynamic loader), and
* importing it succeeds;

otherwise it falls back to the interpreted source and :data:`NOTE` says why in
one line. Without a manifest (a source checkout, or a build without a C
compiler) the source runs and :data:`NOTE` is empty. :data:`IDENTITY` names
the copy in use (``"interpreted"`` or ``"compiled <sha>"``) so that several
users of one process can check they run the same one.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import sys
from types import ModuleType

from . import kernels as _interpreted

__all__ = ["KERNELS", "COMPILED", "NOTE", "IDENTITY", "MANIFEST", "COMPILED_MODULE",
           "load_kernels", "manifest_stamp", "compatibility"]

#: File beside ``kernels.py`` that lists the compiled copies (JSON).
MANIFEST = "kernels_compiled.json"

#: Module name of the compiled copy (its extension files start with it).
COMPILED_MODULE = "kernels_compiled"


def _sha256(path: str) -> str:
    with open(path, "rb") as handle:
        return hashlib.sha256(handle.read()).hexdigest()


def _extension_suffix() -> str:
    return importlib.machinery.EXTENSION_SUFFIXES[0]


def load_kernels(folder: str) -> tuple[ModuleType, str, str]:
    """Return (module, note, identity) for the kernels in ``folder``.

    Parameters
    ----------
    folder : str
        The ``components`` folder holding ``kernels.py`` and, after a compiled
        build, :data:`MANIFEST` and the ``kernels_compiled*`` files.

    Returns
    -------
    tuple
        The module to use, a one-line note ('' unless a compiled copy was
        expected but is not used) and the identity of the copy in use.
    """
    manifest_path = os.path.join(folder, MANIFEST)
    if not os.path.exists(manifest_path):
        return _interpreted, "", "interpreted"
    try:
        with open(manifest_path, encoding="utf-8") as handle:
            manifest = json.load(handle)
        files: dict[str, str] = manifest["files"]
        source_sha = manifest["source_sha256"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        return _interpreted, _fallback(f"its manifest is unreadable ({error})"), "interpreted"
    if source_sha != _sha256(os.path.join(folder, "kernels.py")):
        return _interpreted, _fallback("they were compiled from another kernels.py"), "interpreted"
    main = COMPILED_MODULE + _extension_suffix()
    if main not in files:
        built_for = ", ".join(sorted(n[len(COMPILED_MODULE):] for n in files
                                     if n.startswith(COMPILED_MODULE + ".")))
        return _interpreted, _fallback(f"they were built for {built_for or 'another Python'}, "
                                       f"this is {sys.implementation.cache_tag}"), "interpreted"
    suffix = _extension_suffix()
    for name, sha in sorted(files.items()):
        if not name.endswith(suffix):
            continue
        path = os.path.join(folder, name)
        if not os.path.exists(path):
            return _interpreted, _fallback(f"{name} is missing"), "interpreted"
        if _sha256(path) != sha:
            return _interpreted, _fallback(f"{name} is damaged (hash mismatch)"), "interpreted"
    try:
        module = _import_compiled(folder, sorted(n for n in files if n.endswith(suffix)), main)
    except ImportError as error:
        return _interpreted, _fallback(f"{main} does not load ({error})"), "interpreted"
    return module, "", f"compiled {files[main][:16]}"


def _import_compiled(folder: str, filenames: list[str], main: str) -> ModuleType:
    """Import the compiled copy from ``folder``; mypyc's group library first.

    The entry module imports its library (``kernels_compiled__mypyc``) by name
    inside this package; loading it from its file first lets the copy load from
    any folder, not only from this package's own.
    """
    package = __package__ or "components"
    name = f"{package}.{COMPILED_MODULE}"
    if name in sys.modules:
        return sys.modules[name]
    added: list[str] = []
    try:
        for filename in sorted(filenames, key=lambda n: n == main):  # the entry module last
            module_name = f"{package}.{filename.split('.')[0]}"
            spec = importlib.util.spec_from_file_location(module_name,
                                                          os.path.join(folder, filename))
            if spec is None or spec.loader is None:
                raise ImportError(f"no loader for {filename}")
            module = importlib.util.module_from_spec(spec)
            sys.modules[module_name] = module
            added.append(module_name)
            spec.loader.exec_module(module)
    except BaseException:
        for module_name in added:
            sys.modules.pop(module_name, None)
        raise
    return sys.modules[name]


def _fallback(reason: str) -> str:
    return f"compiled kernels not used, running the interpreted ones: {reason}"


def manifest_stamp(manifest: bytes | None) -> str:
    """The build stamp's word for the compiled kernels: ``compiled-<sha>`` or ``interpreted``."""
    if manifest is None:
        return "interpreted"
    return "compiled-" + hashlib.sha256(manifest).hexdigest()[:16]


def _running_stamp() -> str:
    if not COMPILED:
        return "interpreted"
    with open(os.path.join(_FOLDER, MANIFEST), "rb") as handle:
        return manifest_stamp(handle.read())


def compatibility(expected: str) -> tuple[str, str]:
    """Whether code built with kernels ``expected`` may run on the kernels running here.

    Parameters
    ----------
    expected : str
        A :func:`manifest_stamp` recorded at build time.

    Returns
    -------
    (error, note) : tuple of str
        ``error`` is non-empty when two different compiled copies would meet
        (refuse); ``note`` is non-empty when compiled kernels were expected but
        the interpreted ones run (one line saying why).
    """
    running = _RUNNING
    if expected == running or not expected.startswith("compiled-"):
        return "", ""
    if running != "interpreted":
        return (f"this FMU was built with compiled kernels {expected}, but kernels {running} "
                f"are already running in this process (components from {_FOLDER}); rebuild "
                f"the FMUs with one build or run them in separate processes"), ""
    return "", NOTE or _fallback(f"components were already loaded in this process from "
                                 f"{_FOLDER}")


_FOLDER = os.path.dirname(os.path.abspath(__file__))
KERNELS, NOTE, IDENTITY = load_kernels(_FOLDER)
#: True when :data:`KERNELS` is the compiled copy.
COMPILED = KERNELS is not _interpreted
_RUNNING = _running_stamp()  # read now: an FMU's folder may be deleted while its code runs
