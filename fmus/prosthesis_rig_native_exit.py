"""Let pythonfmu's native library release its interpreter state once at process exit.

A helper module (no ``MODEL_NAME``): the build bundles it into every FMU; the
adapter base calls :func:`guard` at each instantiation.

pythonfmu 0.7.0's ``binaries/linux64/<model>.so`` keeps its interpreter state
(a ``PyState``, which starts and finalizes Python) in a file-static
``std::shared_ptr``, and releases that pointer twice when the process exits:

1. the pointer's C++ static destructor (run by ``exit``'s handlers) drops the
   last reference and frees the control block, but leaves the pointer's words
   in place;
2. the library's ELF destructor ``finalizePythonInterpreter`` (run later by
   ``_dl_fini``) reads those stale words and decrements the count inside the
   freed block, which is where glibc keeps its free-list links.

glibc notices the damage at the next ``free`` in some later exit-time
destructor ("free(): corrupted unsorted chunks", SIGABRT; SIGSEGV if the
stale count happened to read 1): whether it does depends on the heap layout,
hence on the FMU and the host.  Zeroing the pointer's two words after step 1
and before step 2 makes step 2 a no-op, as it is when the pointer is empty.

Python runs its ``atexit`` functions when the interpreter is finalized: in a C
host that pythonfmu started Python for, inside step 1 (the ``PyState``
destructor calls ``Py_Finalize``); in a Python host, before the C exit
handlers, which then find the pointer empty and free nothing (the small state
is left to the operating system).  So :func:`guard` records the pointer of
each FMU library loaded and an ``atexit`` function zeroes them all.  The
library is pinned (``RTLD_NODELETE``) so that the words stay mapped until then.

The pointer is a local symbol, found in the library's ELF symbol table; its
two words are checked against the layout of libstdc++'s in-place control
block (``ptr == block + 16``, the block's vtable pointer) before anything is
recorded: any other binary, platform or layout is left alone.
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import os
import struct
import sys
from pathlib import Path

__all__ = ["guard", "guarded_libraries"]

_STATE = "_ZN12_GLOBAL__N_17pyStateE"   # (anonymous namespace)::pyState
_BLOCK_VTABLE = ("_ZTVSt23_Sp_counted_ptr_inplaceIN9pythonfmu7PyStateESaIS1_E"
                 "LN9__gnu_cxx12_Lock_policyE2EE")
_ANCHOR = "fmi2GetVersion"               # exported: its address gives the load base
_SHT_SYMTAB = 2
_guarded: dict[str, int] = {}            # library path -> address of the pointer's words
_pinned: list = []                       # dlopen handles that keep the libraries mapped


def guarded_libraries() -> dict[str, int]:
    """Library path -> address of its ``pyState`` words, for every library guarded."""
    return dict(_guarded)


def guard(resources: str, model_identifier: str) -> bool:
    """Record the ``pyState`` pointer of the FMU library behind `resources`.

    Parameters
    ----------
    resources : str
        The instance's resources folder (pythonfmu's ``resources`` argument).
    model_identifier : str
        The library's name (``binaries/linux64/<model_identifier>.so``).

    Returns
    -------
    bool
        Whether the library is guarded (now or already).  False outside a
        Linux x86_64 process that loaded that library, or for a binary whose
        symbols or layout differ from pythonfmu 0.7.0's.
    """
    if not (sys.platform.startswith("linux") and ctypes.sizeof(ctypes.c_void_p) == 8):
        return False
    library = Path(resources).resolve().parent / "binaries" / "linux64" / f"{model_identifier}.so"
    key = str(library)
    if key in _guarded:
        return True
    try:
        handle = ctypes.CDLL(key, mode=os.RTLD_NOLOAD | os.RTLD_NODELETE | os.RTLD_NOW)
        symbols = _symbols(library, {_STATE, _BLOCK_VTABLE, _ANCHOR})
    except (OSError, ValueError, struct.error):
        return False
    if len(symbols) != 3:
        return False
    base = ctypes.cast(handle[_ANCHOR], ctypes.c_void_p).value - symbols[_ANCHOR]
    words = base + symbols[_STATE]
    if not _is_in_place_block(words, base + symbols[_BLOCK_VTABLE] + 16):
        return False
    if not _guarded:
        atexit.register(_release_once)
    _guarded[key] = words
    _pinned.append(handle)
    return True


def _is_in_place_block(words: int, vtable_pointer: int) -> bool:
    """True if the two words at `words` are a live ``make_shared`` pointer of that vtable."""
    pointer, block = (ctypes.c_size_t.from_address(words + 8 * i).value for i in range(2))
    return bool(block) and pointer == block + 16 and \
        ctypes.c_size_t.from_address(block).value == vtable_pointer


def _release_once() -> None:
    """Empty every recorded pointer, so the ELF destructor finds nothing to release."""
    for words in _guarded.values():
        ctypes.memset(words, 0, 16)


def _symbols(library: Path, names: set[str]) -> dict[str, int]:
    """``st_value`` of each of `names` in the ELF64 little-endian ``.symtab`` of `library`.

    A few lines of ``struct`` rather than an ELF library: this runs inside the
    FMU, in whatever Python the host provides (numpy is its only requirement).
    The answer is remembered per content (every FMU of a build carries the same
    library under its own name), so the table is searched once per process.
    """
    data = library.read_bytes()
    key = (hashlib.sha256(data).digest(), frozenset(names))
    if key not in _SYMBOLS_SEEN:
        _SYMBOLS_SEEN[key] = _search_symbols(library, data, names)
    return dict(_SYMBOLS_SEEN[key])


#: (SHA-256 of a library, names) -> what _search_symbols found.
_SYMBOLS_SEEN: dict[tuple, dict[str, int]] = {}


def _search_symbols(library: Path, data: bytes, names: set[str]) -> dict[str, int]:
    """The search of :func:`_symbols` in the bytes `data` of `library`."""
    if data[:6] != b"\x7fELF\x02\x01":
        raise ValueError(f"{library} is not an ELF64 little-endian file")
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize)
                for i in range(shnum)]
    found = {}
    for _, kind, _, _, offset, size, link, _, _, entsize in sections:
        if kind != _SHT_SYMTAB:
            continue
        strings = sections[link][4]
        for start in range(offset, offset + size, entsize):
            name_at, _, _, _, value, _ = struct.unpack_from("<IBBHQQ", data, start)
            end = data.index(b"\0", strings + name_at)
            name = data[strings + name_at:end].decode("ascii", "replace")
            if name in names:
                found[name] = value
    return found
