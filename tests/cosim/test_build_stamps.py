"""The up-to-date check of ``cosim build``: a stamp of the inputs, never a stale artefact.

A private tree (the adapter base, one FMU script and a copy of ``components``)
is built into a temporary folder; every change of an input must rebuild, and
an unchanged tree must be accepted from the stamp without making any FMU's
members again.
"""

import json
import os
import shutil
import zipfile
from pathlib import Path

import pytest

from prosthesis_rig_cosim.rig import build, stamps, systems

ROOT = Path(__file__).parents[2]
SCRIPT = ROOT / "tests" / "fmus" / "scripts" / "prosthesis_rig_test_gain.py"


@pytest.fixture
def tree(tmp_path, monkeypatch):
    """(fmus folder, components folder, FMU folder) of a private one-FMU project."""
    fmus = tmp_path / "fmus"
    fmus.mkdir()
    for name in ("prosthesis_rig_fmi.py", "prosthesis_rig_native_exit.py", "prosthesis_rig_hot.py"):
        shutil.copy(ROOT / "fmus" / name, fmus)
    shutil.copytree(ROOT / "fmus" / "runtime", fmus / "runtime")
    shutil.copy(SCRIPT, fmus)
    components = tmp_path / "components"
    shutil.copytree(ROOT / "components", components,
                    ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(build, "_fmus_dir", lambda: fmus)
    monkeypatch.setattr(build, "_components_dir", lambda: components)
    monkeypatch.setattr(stamps, "stamp_dir", lambda: tmp_path / "stamps")
    return fmus, components, tmp_path / "out"


def _build(dest):
    lines = []
    paths = build.build_all(dest, report=lines.append)
    return paths, lines


def _forbid_full_check(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the full check ran although nothing changed")
    monkeypatch.setattr(build, "_members_for", refuse)


def test_unchanged_sources_are_accepted_from_the_stamp(tree, monkeypatch):
    _, _, dest = tree
    (fmu,), lines = _build(dest)
    assert lines == [f"built {fmu}"] and fmu.name == "AdapterTestGain.fmu"
    _forbid_full_check(monkeypatch)
    assert _build(dest) == ([fmu], [])


@pytest.mark.parametrize("change", ["component", "script", "adapter", "hot paths", "runtime",
                                    "new helper"])
def test_any_source_change_rebuilds(tree, change):
    fmus, components, dest = tree
    (fmu,), _ = _build(dest)
    before = zipfile.ZipFile(fmu).read("resources/source_hash.txt")
    edited = {"component": components / "plant.py", "script": fmus / SCRIPT.name,
              "adapter": fmus / "prosthesis_rig_fmi.py",
              "hot paths": fmus / "prosthesis_rig_hot.py",
              "runtime": fmus / "runtime" / "rig_fmi2.c",
              "new helper": fmus / "prosthesis_rig_helper.py"}[change]
    # same size and the same time stamp as before: only the content tells
    if edited.exists():
        data, stat = edited.read_bytes(), edited.stat()
        edited.write_bytes(data[:-1] + (b"#" if data[-1:] != b"#" else b" "))
        os.utime(edited, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    else:
        edited.write_text("HELPER = 1\n")
    (again,), lines = _build(dest)
    assert lines == [f"built {fmu}"], f"a change of the {change} must rebuild"
    after = zipfile.ZipFile(again).read("resources/source_hash.txt")
    assert after != before
    if change == "new helper":
        assert "resources/prosthesis_rig_helper.py" in zipfile.ZipFile(again).namelist()


def test_a_replaced_or_deleted_fmu_is_checked_in_full(tree):
    _, _, dest = tree
    (fmu,), _ = _build(dest)
    good = fmu.read_bytes()
    fmu.write_bytes(b"not an FMU")
    assert _build(dest)[1] == [f"built {fmu}"] and fmu.read_bytes() == good
    fmu.unlink()
    assert _build(dest)[1] == [f"built {fmu}"] and fmu.read_bytes() == good


def test_a_damaged_stamp_means_a_full_check_not_a_failure(tree):
    _, _, dest = tree
    (fmu,), _ = _build(dest)
    (stamp,) = (tree[0].parent / "stamps").glob("fmus-*.json")
    stamp.write_text("{not json")
    assert _build(dest) == ([fmu], []), "the FMU is current: the full check finds it so"
    assert json.loads(stamp.read_text())["outputs"][0][0] == str(fmu), "and stamps it again"


def test_archive_is_repackaged_when_a_parameter_set_changes(tmp_path, monkeypatch):
    monkeypatch.setattr(stamps, "stamp_dir", lambda: tmp_path / "stamps")
    sources = tmp_path / "ssp"
    shutil.copytree(ROOT / "ssp", sources, ignore=shutil.ignore_patterns("*.ssp"))
    fmus = build.build_all(report=None)
    archive = sources / "rpbc_nominal.ssp"
    lines = []
    systems.package(archive, fmus, report=lines.append)
    with monkeypatch.context() as patch:
        patch.setattr(systems, "_members", lambda *a: pytest.fail("full check of an "
                                                                  "unchanged archive"))
        systems.package(archive, fmus, report=lines.append)
    assert lines == [f"packaged {archive}"]
    ssv = sources / "parameters" / "paper_gait.ssv"
    ssv.write_text(ssv.read_text().replace('value="', 'value="1', 1))
    systems.package(archive, fmus, report=lines.append)
    assert lines == [f"packaged {archive}"] * 2, "a changed parameter set repackages"


# -- the bytecode shipped in each FMU --------------------------------------------------

def test_every_python_member_has_checked_hash_bytecode_of_its_source(tree):
    """PEP 552 checked-hash pycs: Python runs one only while the source matches it."""
    import importlib.util
    import sys

    (fmu,), _ = _build(tree[2])
    archive = zipfile.ZipFile(fmu)
    sources = [n for n in archive.namelist() if n.endswith(".py")]
    assert "resources/prosthesis_rig_components/plant.py" in sources
    for name in sources:
        folder, _, file = name.rpartition("/")
        pyc = archive.read(f"{folder}/__pycache__/{file[:-3]}.{sys.implementation.cache_tag}.pyc")
        assert pyc[:4] == importlib.util.MAGIC_NUMBER, name
        assert int.from_bytes(pyc[4:8], "little") == 0b11, f"{name}: hash-based and checked"
        assert pyc[8:16] == importlib.util.source_hash(archive.read(name)), name


def test_a_build_in_another_process_gives_the_same_bytes(tmp_path):
    """The bytecode must not depend on the building process (reference counts, hash seed)."""
    import subprocess
    import sys

    here = build.build_fmu(SCRIPT, tmp_path / "here")
    code = ("import sys; from prosthesis_rig_cosim.rig.build import build_fmu; "
            "import numpy, fmpy, lxml.etree  # another process state\n"
            f"build_fmu({str(SCRIPT)!r}, {str(tmp_path / 'there')!r})")
    env = dict(os.environ, PYTHONHASHSEED="12345")
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=tmp_path)
    assert (tmp_path / "there" / here.name).read_bytes() == here.read_bytes()


def test_an_fmu_imports_its_modules_without_compiling_them(tmp_path):
    """Instantiating the system's FMUs compiles none of their modules from source."""
    import subprocess
    import sys

    code = """
import importlib._bootstrap_external as be, json, sys
import prosthesis_rig_cosim as cosim
compiled = []
original = be.SourceLoader.source_to_code
def source_to_code(self, data, path, *, _optimize=-1):
    compiled.append(path)
    return original(self, data, path, _optimize=_optimize)
be.SourceLoader.source_to_code = source_to_code
r = cosim.simulate(sys.argv[1], stop_time=0.001, output_dir=sys.argv[2])
print(json.dumps([r.success, [p for p in compiled if "/resources/" in p]]))
"""
    from prosthesis_rig_cosim.rig.artefacts import ensure_built
    archive = ensure_built(ROOT / "ssp" / "rpbc_backlash.ssp", report=None)
    run = subprocess.run([sys.executable, "-c", code, str(archive), str(tmp_path)],
                         capture_output=True, text=True, check=True)
    assert json.loads(run.stdout.splitlines()[-1]) == [True, []]


def test_bytecode_caches_are_written_and_leave_the_stamp_alone(tree, monkeypatch):
    """``cosim build`` writes the components' ``.pyc`` files (also where
    PYTHONDONTWRITEBYTECODE is set), each valid for its source, and that is no
    change of the build's inputs."""
    import importlib.util

    _, components, dest = tree
    (fmu,), _ = _build(dest)
    assert build.compile_bytecode()
    sources = sorted(components.rglob("*.py"))
    assert sources
    for source in sources:
        cached = Path(importlib.util.cache_from_source(str(source)))
        header = cached.read_bytes()[:16]
        assert header[:4] == importlib.util.MAGIC_NUMBER, source
        if int.from_bytes(header[4:8], "little") == 0:   # checked by time and size (PEP 552)
            assert int.from_bytes(header[12:16], "little") == source.stat().st_size, source
    _forbid_full_check(monkeypatch)
    assert _build(dest) == ([fmu], [])


def test_an_fmu_imports_pythonfmu_without_its_builder(tmp_path, fmus):
    """The FMU's copy of pythonfmu loads the slave side only; ``FmuBuilder`` is
    still there, imported when asked for."""
    import subprocess
    import sys

    folder = tmp_path / "fmu"
    zipfile.ZipFile(next(iter(fmus.values()))).extractall(folder)
    probe = ("import sys; sys.path.insert(0, sys.argv[1]); import pythonfmu; "
             "print(pythonfmu.__file__.startswith(sys.argv[1]), 'pythonfmu.builder' in sys.modules, "
             "pythonfmu.Fmi2Slave.__name__); print(pythonfmu.FmuBuilder.__name__, "
             "'pythonfmu.builder' in sys.modules)")
    run = subprocess.run([sys.executable, "-I", "-c", probe, str(folder / "resources")],
                         capture_output=True, text=True, check=True)
    assert run.stdout.split() == ["True", "False", "Fmi2Slave", "FmuBuilder", "True"]
    assert build.bundled_pythonfmu_init(b"x = 1\n") == b"x = 1\n"
