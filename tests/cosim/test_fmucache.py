"""The content-addressed FMU extraction cache: reuse, a changed archive, damage, races, limits."""

import os
import threading
import time
import zipfile
from pathlib import Path

import pytest

from prosthesis_rig_cosim import fmucache
from prosthesis_rig_cosim.errors import SspError
from prosthesis_rig_cosim.fmucache import place_fmu
from prosthesis_rig_cosim.ssp import ExtractionBudget


def _archive(path, files):
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    return path


def _tree(folder):
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


FILES = {"modelDescription.xml": b"<fmiModelDescription/>", "resources/a.py": b"x = 1\n",
         "binaries/linux64/m.so": bytes(range(256)) * 40}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv(fmucache.ENV, str(root))
    return root


def _entries(root):
    return sorted(p.name for p in root.iterdir()
                  if not p.name.startswith(".") and p.name != fmucache._MEMO)


def test_second_run_links_to_the_first_extraction_and_charges_the_same_budget(tmp_path, cache):
    fmu = _archive(tmp_path / "m.fmu", FILES)
    budgets = [ExtractionBudget(), ExtractionBudget()]
    for k, budget in enumerate(budgets):
        place_fmu(fmu, tmp_path / f"run{k}", budget=budget)
    first, second = tmp_path / "run0", tmp_path / "run1"
    assert first.is_symlink() and second.is_symlink()
    assert os.readlink(first) == os.readlink(second)
    assert _tree(first) == _tree(second) == FILES
    assert budgets[0].used == budgets[1].used == sum(map(len, FILES.values()))
    assert len(_entries(cache)) == 1
    assert (cache / ".").stat().st_mode & 0o077 == 0


def test_a_changed_archive_gets_its_own_extraction(tmp_path, cache):
    fmu = tmp_path / "m.fmu"
    place_fmu(_archive(fmu, FILES), tmp_path / "old")
    changed = dict(FILES, **{"resources/a.py": b"x = 2\n"})
    place_fmu(_archive(fmu, changed), tmp_path / "new")
    assert _tree(tmp_path / "new") == changed and _tree(tmp_path / "old") == FILES
    assert len(_entries(cache)) == 2


@pytest.mark.parametrize("damage", [
    lambda d: (d / "resources/a.py").write_bytes(b"import os\n"),       # edited in place
    lambda d: (d / "binaries/linux64/m.so").unlink(),                  # removed by a cleaner
    lambda d: os.utime(d / "modelDescription.xml", ns=(0, 0)),          # touched
])
def test_a_damaged_extraction_is_replaced(tmp_path, cache, damage):
    fmu = _archive(tmp_path / "m.fmu", FILES)
    place_fmu(fmu, tmp_path / "run0")
    damage(tmp_path / "run0")
    place_fmu(fmu, tmp_path / "run1")
    assert _tree(tmp_path / "run1") == FILES
    assert len(_entries(cache)) == 1


def test_off_or_an_unsafe_folder_extracts_into_the_run(tmp_path, monkeypatch):
    fmu = _archive(tmp_path / "m.fmu", FILES)
    monkeypatch.setenv(fmucache.ENV, "off")
    place_fmu(fmu, tmp_path / "off")
    shared = tmp_path / "shared"
    shared.mkdir(mode=0o777)
    shared.chmod(0o777)   # writable by others: its entries could be anyone's code
    monkeypatch.setenv(fmucache.ENV, str(shared))
    place_fmu(fmu, tmp_path / "unsafe")
    monkeypatch.setenv(fmucache.ENV, str(tmp_path / "a+b"))   # not URI-safe
    place_fmu(fmu, tmp_path / "plus")
    for name in ("off", "unsafe", "plus"):
        folder = tmp_path / name
        assert folder.is_dir() and not folder.is_symlink() and _tree(folder) == FILES
    assert list(shared.iterdir()) == [] and not (tmp_path / "a+b").exists()


def test_the_checks_and_the_budget_of_an_extraction_still_apply(tmp_path, cache):
    slip = _archive(tmp_path / "slip.fmu", {"../evil.py": b"1"})
    with pytest.raises(SspError, match="zip slip"):
        place_fmu(slip, tmp_path / "slip")
    fmu = _archive(tmp_path / "m.fmu", FILES)
    place_fmu(fmu, tmp_path / "first")
    budget = ExtractionBudget(limit=100)
    with pytest.raises(SspError, match="over the limit of 100 bytes"):
        place_fmu(fmu, tmp_path / "cached", budget=budget)   # a hit is charged as well
    assert _entries(cache) and not any(p.name.startswith(".new-") for p in cache.iterdir())


def test_concurrent_runs_share_one_complete_extraction(tmp_path, cache):
    fmu = _archive(tmp_path / "m.fmu", FILES)
    errors = []

    def run(k):
        try:
            place_fmu(fmu, tmp_path / f"run{k}")
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=run, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert all(_tree(tmp_path / f"run{k}") == FILES for k in range(8))
    assert len(_entries(cache)) == 1
    assert not any(p.name.startswith(".new-") for p in cache.iterdir())


def test_idle_entries_beyond_the_limit_are_pruned_when_one_is_added(tmp_path, cache, monkeypatch):
    monkeypatch.setattr(fmucache, "MAX_ENTRIES", 2)
    monkeypatch.setattr(fmucache, "MIN_IDLE_SECONDS", 10.0)
    for k in range(4):
        place_fmu(_archive(tmp_path / f"m{k}.fmu", dict(FILES, k=str(k).encode())),
                  tmp_path / f"run{k}")
    assert len(_entries(cache)) == 4          # none idle long enough yet
    old = time.time() - 100.0
    for name in _entries(cache):
        os.utime(cache / name, (old, old))
    place_fmu(tmp_path / "m3.fmu", tmp_path / "again")   # a hit: nothing added, nothing pruned
    assert len(_entries(cache)) == 4
    place_fmu(_archive(tmp_path / "m4.fmu", dict(FILES, k=b"4")), tmp_path / "run4")
    kept = _entries(cache)
    assert len(kept) == 2 and os.path.basename(os.path.dirname(os.readlink(tmp_path / "run4"))) in kept
    assert os.path.basename(os.path.dirname(os.readlink(tmp_path / "again"))) in kept
    assert _tree(tmp_path / "run4")["k"] == b"4"


def test_rewritten_bytecode_is_no_damage(tmp_path, cache):
    fmu = _archive(tmp_path / "m.fmu", dict(FILES, **{"resources/__pycache__/a.pyc": b"old"}))
    place_fmu(fmu, tmp_path / "run0")
    (tmp_path / "run0" / "resources/__pycache__/a.pyc").write_bytes(b"rewritten by Python")
    place_fmu(fmu, tmp_path / "run1")
    assert (tmp_path / "run1" / "resources/__pycache__/a.pyc").read_bytes() == b"rewritten by Python"


def test_a_killed_extraction_is_cleared_only_once_stale(tmp_path, cache, monkeypatch):
    place_fmu(_archive(tmp_path / "m0.fmu", FILES), tmp_path / "run0")
    fresh, stale = cache / ".new-fresh", cache / ".new-stale"
    for folder in (fresh, stale):
        (folder / "fmu").mkdir(parents=True)
    old = time.time() - fmucache.STALE_PRIVATE_SECONDS - 10.0
    os.utime(stale, (old, old))
    place_fmu(_archive(tmp_path / "m1.fmu", dict(FILES, k=b"1")), tmp_path / "run1")
    assert fresh.exists() and not stale.exists()


def _settled(path, seconds=10.0):
    """`path` as if last written `seconds` ago (its change time stays now: not settled)."""
    past = time.time() - seconds
    os.utime(path, (past, past))


def _stored_archive(path, files):
    """An archive of `files`, uncompressed and with fixed time stamps: its size
    depends on the sizes of the files only."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
        for name, data in files.items():
            zf.writestr(zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0)), data)
    return path


def _ssp_with(tmp_path, name, fmu_files):
    """An SSP archive holding one FMU, and that FMU as a run extracts it."""
    inner = _stored_archive(tmp_path / "inner.fmu", fmu_files)
    ssp = _stored_archive(tmp_path / name, {"resources/m.fmu": inner.read_bytes()})
    extracted = tmp_path / f"{name}-resources" / "m.fmu"
    extracted.parent.mkdir(exist_ok=True)
    extracted.write_bytes(inner.read_bytes())
    return ssp, extracted


def test_the_digest_of_an_fmu_in_a_settled_archive_is_remembered(tmp_path, cache, monkeypatch):
    ssp, fmu = _ssp_with(tmp_path, "s.ssp", FILES)
    monkeypatch.setattr(fmucache, "SETTLED_SECONDS", 0.0)   # the archive is old enough
    place_fmu(fmu, tmp_path / "run0", origin=(ssp, "resources/m.fmu"))
    hashed = []
    monkeypatch.setattr(fmucache, "_digest", lambda path: hashed.append(path) or "x" * 64)
    place_fmu(fmu, tmp_path / "run1", origin=(ssp, "resources/m.fmu"))
    assert hashed == [] and os.readlink(tmp_path / "run0") == os.readlink(tmp_path / "run1")
    assert _tree(tmp_path / "run1") == FILES
    place_fmu(fmu, tmp_path / "run2", origin=(ssp, "resources/other.fmu"))
    assert hashed == [fmu], "another member of the archive is hashed"


def test_a_rewritten_archive_is_hashed_again_even_with_its_old_times(tmp_path, cache, monkeypatch):
    monkeypatch.setattr(fmucache, "SETTLED_SECONDS", 0.0)
    ssp, fmu = _ssp_with(tmp_path, "s.ssp", FILES)
    info = ssp.stat()
    place_fmu(fmu, tmp_path / "run0", origin=(ssp, "resources/m.fmu"))
    changed = {**FILES, "resources/a.py": b"x = 2\n"}   # same size
    _, fmu = _ssp_with(tmp_path, "s.ssp", changed)
    os.utime(ssp, ns=(info.st_atime_ns, info.st_mtime_ns))   # mtime back: ctime moves on
    assert ssp.stat().st_size == info.st_size
    place_fmu(fmu, tmp_path / "run1", origin=(ssp, "resources/m.fmu"))
    assert _tree(tmp_path / "run1") == changed
    assert len(_entries(cache)) == 2


def test_an_archive_changed_just_now_is_not_remembered(tmp_path, cache, monkeypatch):
    ssp, fmu = _ssp_with(tmp_path, "s.ssp", FILES)
    _settled(ssp)
    place_fmu(fmu, tmp_path / "run0", origin=(ssp, "resources/m.fmu"))
    assert not (cache / fmucache._MEMO).exists(), "a change time of now is not settled"
    monkeypatch.setattr(fmucache, "SETTLED_SECONDS", 0.0)
    place_fmu(fmu, tmp_path / "run1", origin=(ssp, "resources/m.fmu"))
    assert len(fmucache._read_memo(cache)) == 1


def test_a_member_not_yet_written_is_written_only_when_its_file_is_read(tmp_path, cache,
                                                                        monkeypatch):
    """`extract` of place_fmu: a member the memo knows, in the cache, is never written;
    unknown, or outside the cache, it is written (once) before it is read."""
    monkeypatch.setattr(fmucache, "SETTLED_SECONDS", 0.0)
    ssp, ready = _ssp_with(tmp_path, "s.ssp", FILES)
    missing = tmp_path / "not-yet" / "m.fmu"
    writes = []

    def extract():
        writes.append(1)
        missing.parent.mkdir(exist_ok=True)
        missing.write_bytes(ready.read_bytes())

    place_fmu(missing, tmp_path / "run0", origin=(ssp, "resources/m.fmu"), extract=extract)
    assert writes == [1] and _tree(tmp_path / "run0") == FILES, "unknown: written, then hashed"
    missing.unlink()
    place_fmu(missing, tmp_path / "run1", origin=(ssp, "resources/m.fmu"), extract=extract)
    assert writes == [1] and not missing.exists(), "remembered and cached: never written"
    assert os.readlink(tmp_path / "run0") == os.readlink(tmp_path / "run1")
    monkeypatch.setenv(fmucache.ENV, "off")
    place_fmu(missing, tmp_path / "run2", origin=(ssp, "resources/m.fmu"), extract=extract)
    assert writes == [1, 1] and _tree(tmp_path / "run2") == FILES, "no cache: extracted"


def test_a_value_derived_from_an_entry_is_kept_with_it(tmp_path, cache):
    fmu = _archive(tmp_path / "m.fmu", FILES)
    for k in range(2):
        place_fmu(fmu, tmp_path / f"run{k}")
    calls = []

    def make(value="read"):
        calls.append(value)
        return {"value": value}

    assert fmucache.remembered(tmp_path / "run0", "md", "v1", make) == {"value": "read"}
    assert fmucache.remembered(tmp_path / "run1", "md", "v1", make) == {"value": "read"}
    assert calls == ["read"], "the second run of the same FMU unpickles it"
    assert fmucache.remembered(tmp_path / "run1", "md", "v2", lambda: make("v2")) == {"value": "v2"}
    assert calls == ["read", "v2"], "a value of another version is made again"

    def fail():
        raise ValueError("unreadable")
    with pytest.raises(ValueError):
        fmucache.remembered(tmp_path / "run0", "other", "v1", fail)
    assert not list((cache).glob("*/other.pickle")), "a failure is not kept"
    assert len(_entries(cache)) == 1


def test_a_value_of_an_fmu_outside_the_cache_is_made_every_time(tmp_path, monkeypatch):
    monkeypatch.setenv(fmucache.ENV, "off")
    fmu = _archive(tmp_path / "m.fmu", FILES)
    place_fmu(fmu, tmp_path / "run0")
    calls = []
    for _ in range(2):
        fmucache.remembered(tmp_path / "run0", "md", "v1", lambda: calls.append(1))
    assert calls == [1, 1]
