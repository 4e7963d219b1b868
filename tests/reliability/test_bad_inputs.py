"""Bad input through ``cosim run``: exit code 2 and one line naming the culprit.

Each case builds a small faulty system in tmp_path from the test FMUs (or
uses our real archives) and runs the CLI in a subprocess, as a user would.
The expectation is the exact exit code, a one-line ``cosim: error: ...`` on
stderr containing the given text (which names the file, element, instance or
option at fault), no traceback, and no temporary folder left behind.
"""

import io
import struct
import zipfile
from pathlib import Path

import pytest

import ssd_writer as w

ROOT = Path(__file__).resolve().parent.parent.parent
UNITS = ("m", "s")


# -- builders -------------------------------------------------------------------

def _comp_src():
    return w.component("src", "resources/CosimTestCounter.fmu",
                       [("y", "output"), ("n", "output", "Integer")])


def _comp_gain(bindings=()):
    return w.component("gain", "resources/CosimTestGain.fmu",
                       [("u", "input"), ("y", "output")], bindings)


def _comp_mass():
    return w.component("mass", "resources/CosimTestMass.fmu",
                       [("F", "input"), ("x", "output")])


def _files(fmus, extra=None):
    files = {f"resources/{m}.fmu": fmus[m]
             for m in ("CosimTestCounter", "CosimTestGain", "CosimTestMass")}
    files.update(extra or {})
    return files


def _system(tmp_path, fmus, comps=None, conns=None, extra=None, text=None, name="bad"):
    comps = comps if comps is not None else [_comp_src(), _comp_gain(), _comp_mass()]
    conns = conns if conns is not None else [w.connection("src.y", "gain.u")]
    text = text or w.ssd(comps, conns, units=UNITS, start=0, stop=0.1, step=0.05)
    return w.write_ssp(tmp_path / f"{name}.ssp", text, _files(fmus, extra))


def _good(tmp_path, fmus):
    return _system(tmp_path, fmus, name="good")


def _fmu_variant(src, dest, *, md=None, drop_prefix=None):
    """Copy FMU `src` to `dest`, rewriting modelDescription.xml and/or dropping members."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            if drop_prefix and info.filename.startswith(drop_prefix):
                continue
            data = zin.read(info.filename)
            if info.filename == "modelDescription.xml" and md is not None:
                data = md(data.decode()).encode()
            zout.writestr(info.filename, data)
    return dest


def _with_gain_variant(tmp_path, fmus, **kw):
    variant = _fmu_variant(fmus["CosimTestGain"], tmp_path / "Variant.fmu", **kw)
    return _system(tmp_path, fmus, extra={"resources/CosimTestGain.fmu": variant})


def _model_exchange_only(text):
    start = text.index("<CoSimulation")
    end = text.index(">", start) + 1
    me = text[start:end].replace("<CoSimulation", "<ModelExchange")
    me = me.replace('canHandleVariableCommunicationStepSize="true"', "")
    return text[:start] + me + text[end:]


def _fmi1(text):
    return text.replace('fmiVersion="2.0"', 'fmiVersion="1.0"', 1)


def _source(tmp_path, fmus, source):
    gain = w.component("gain", source, [("u", "input"), ("y", "output")])
    return _system(tmp_path, fmus, comps=[_comp_src(), gain, _comp_mass()])


def _bomb(tmp_path, fmus):
    """A zip whose one member declares 3 GiB uncompressed (the cap is 2 GiB)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("resources/zeros.bin", b"\0" * 1024)
    data = bytearray(buf.getvalue())
    cd = data.rindex(b"PK\x01\x02")
    struct.pack_into("<I", data, cd + 24, 3 * 1024 ** 3)   # uncompressed size
    bomb_path = tmp_path / "bomb.ssp"
    bomb_path.write_bytes(bytes(data))
    return bomb_path


def _lying_member(tmp_path, fmus):
    """A member that inflates to more than its declared size (CRC/size lie)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", b"\0" * 100000)
    data = bytearray(buf.getvalue())
    for sig, off in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):
        pos = data.index(sig)
        struct.pack_into("<I", data, pos + off, 10)
    path = tmp_path / "liar.ssp"
    path.write_bytes(bytes(data))
    return path


def _ssv_binding(tmp_path, fmus, ssv_text):
    gain = _comp_gain([w.binding(source="resources/bad.ssv")])
    return _system(tmp_path, fmus, comps=[_comp_src(), gain, _comp_mass()],
                   extra={"resources/bad.ssv": ssv_text})


_BAD_SSV = ('<?xml version="1.0"?>\n<ssv:ParameterSet version="1.0" name="x" '
            'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues">'
            '<ssv:Parameters><ssv:Parameter name="k"><ssv:Real/></ssv:Parameter>'
            '</ssv:Parameters></ssv:ParameterSet>\n')
_BAD_SSM = ('<?xml version="1.0"?>\n<ssm:ParameterMapping version="1.0" '
            'xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping">'
            '<ssm:MappingEntry target="k"/></ssm:ParameterMapping>\n')
_GOOD_SSV = w.ssv_file([("kk", "Real", 3.0)])


def _ssm_binding(tmp_path, fmus):
    b = '<ssd:ParameterBinding source="resources/p.ssv"><ssd:ParameterMapping source="resources/bad.ssm"/></ssd:ParameterBinding>'
    gain = _comp_gain([b])
    return _system(tmp_path, fmus, comps=[_comp_src(), gain, _comp_mass()],
                   extra={"resources/p.ssv": _GOOD_SSV, "resources/bad.ssm": _BAD_SSM})


def _binding(tmp_path, fmus, params):
    gain = _comp_gain([w.binding(params)])
    return _system(tmp_path, fmus, comps=[_comp_src(), gain, _comp_mass()])


def _conn(tmp_path, fmus, *conns):
    return _system(tmp_path, fmus, conns=[w.connection(a, b) for a, b in conns])


def _schema_invalid_ssd(tmp_path, fmus):
    text = w.ssd([_comp_src(), _comp_gain(), _comp_mass()], [w.connection("src.y", "gain.u")],
                 units=UNITS, start=0, stop=0.1, step=0.05)
    text = text.replace("<ssd:Elements>", "<ssd:Elements><ssd:Bogus/>", 1)
    return _system(tmp_path, fmus, text=text)


def _kind_mismatch(tmp_path, fmus):
    gain = w.component("gain", "resources/CosimTestGain.fmu",
                       [("u", "input"), ("y", "input")])
    return _system(tmp_path, fmus, comps=[_comp_src(), gain, _comp_mass()])


def _not_zip(tmp_path, fmus):
    p = tmp_path / "plain.ssp"
    p.write_text("this is not a zip archive\n")
    return p


def _no_ssd(tmp_path, fmus):
    return w.write_ssp(tmp_path / "nossd.ssp", "", _files(fmus)).parent / _rename_ssd(
        tmp_path / "nossd.ssp")


def _rename_ssd(path):
    tmp = path.with_name("nossd2.ssp")
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(tmp, "w") as zout:
        for info in zin.infolist():
            if info.filename != "SystemStructure.ssd":
                zout.writestr(info.filename, zin.read(info.filename))
        zout.writestr("Other.ssd", "<x/>")
    return tmp.name


def _xml_syntax(tmp_path, fmus):
    return _system(tmp_path, fmus, text='<?xml version="1.0"?>\n<ssd:SystemStructureDescription <oops\n')


def _zip_slip(tmp_path, fmus):
    return _system(tmp_path, fmus, extra={"../../escaped.txt": "boom"})


def _with(args):
    """A case whose system is the good one, with extra CLI arguments."""
    return lambda tmp_path, fmus: (_good(tmp_path, fmus), *args)


#: (id, builder -> path or (path, *extra args), text the one-line message contains)
CASES = [
    ("not-a-zip", _not_zip, "plain.ssp: not a readable zip archive"),
    ("no-systemstructure", _no_ssd, "nossd2.ssp: archive has no SystemStructure.ssd"),
    ("xml-syntax", _xml_syntax, "SystemStructure.ssd: not well-formed XML"),
    ("ssd-schema", _schema_invalid_ssd, "SystemStructure.ssd (line 2)"),
    ("ssv-schema", lambda t, f: _ssv_binding(t, f, _BAD_SSV), "resources/bad.ssv (line 2): Element"),
    ("ssm-schema", _ssm_binding, "resources/bad.ssm (line 2): Element"),
    ("fmu-missing", lambda t, f: _source(t, f, "resources/Nope.fmu"),
     "component 'gain': FMU 'resources/Nope.fmu' not found"),
    ("model-exchange-only", lambda t, f: _with_gain_variant(t, f, md=_model_exchange_only),
     "component 'gain': "),
    ("fmi-1.0", lambda t, f: _with_gain_variant(t, f, md=_fmi1),
     "is an FMI 1.0 FMU; only FMI 2.0 co-simulation is supported"),
    ("no-platform-binary",
     lambda t, f: _with_gain_variant(t, f, drop_prefix="binaries/linux64"),
     "component 'gain'"),
    ("absolute-source", lambda t, f: _source(t, f, "/tmp/CosimTestGain.fmu"),
     "component 'gain' source '/tmp/CosimTestGain.fmu' is absolute"),
    ("file-uri-source", lambda t, f: _source(t, f, "file:///tmp/CosimTestGain.fmu"),
     "component 'gain' source 'file:///tmp/CosimTestGain.fmu' is absolute"),
    ("other-uri-scheme", lambda t, f: _source(t, f, "proxyfmu://localhost?file=g.fmu"),
     "component 'gain' source 'proxyfmu://localhost?file=g.fmu' uses the URI scheme "
     "'proxyfmu'"),
    ("dotdot-source", lambda t, f: _source(t, f, "../../CosimTestGain.fmu"),
     "component 'gain' source '../../CosimTestGain.fmu' points outside"),
    ("zip-slip", _zip_slip, "member '../../escaped.txt' would be extracted outside"),
    ("zip-bomb", _bomb, "bomb.ssp: uncompressed size 3221225472 bytes exceeds the limit"),
    ("size-lie", _lying_member, "liar.ssp"),
    ("unknown-element", lambda t, f: _conn(t, f, ("nobody.y", "gain.u")),
     "names unknown component 'nobody'"),
    ("unknown-connector", lambda t, f: _conn(t, f, ("src.zz", "gain.u")),
     "component 'src' has no connector 'zz'"),
    ("output-to-output", lambda t, f: _conn(t, f, ("src.y", "gain.y")), "gain.y"),
    ("input-to-input", lambda t, f: _conn(t, f, ("mass.F", "gain.u")), "mass.F"),
    ("two-sources", lambda t, f: _conn(t, f, ("src.y", "gain.u"), ("mass.x", "gain.u")),
     "input gain.u has a second source"),
    ("type-mismatch", lambda t, f: _conn(t, f, ("src.n", "gain.u")), "src.n"),
    ("incompatible-units", lambda t, f: _conn(t, f, ("mass.x", "gain.u")), "mass.x"),
    ("kind-vs-causality", _kind_mismatch, "gain.y"),
    ("binding-wrong-type", lambda t, f: _binding(t, f, [("k", "Boolean", True)]),
     "gain.k: a Boolean value True does not fit the Real variable"),
    ("set-nan", _with(["--set", "gain.k=nan"]), "gain.k: value nan is not finite"),
    ("set-inf", _with(["--set", "gain.k=inf"]), "gain.k: value inf is not finite"),
    ("set-below-min", _with(["--set", "mass.m=-1"]),
     "mass.m: value -1.0 is below the minimum 1e-09"),
    ("set-unknown", _with(["--set", "gain.nope=1"]), "gain.nope"),
    ("set-not-a-number", _with(["--set", "gain.k=abc"]), "gain.k: 'abc' is not a valid Real"),
    ("set-malformed", _with(["--set", "gain.k"]), "'gain.k' is not of the form"),
    ("step-zero", _with(["--step-size", "0"]), "step size must be positive and finite; got 0.0"),
    ("step-negative", _with(["--step-size", "-0.01"]),
     "step size must be positive and finite; got -0.01"),
    ("step-nan", _with(["--step-size", "nan"]), "step size must be positive and finite; got nan"),
    ("step-inf", _with(["--step-size", "inf"]), "step size must be positive and finite; got inf"),
    ("stop-before-start", _with(["--start-time", "1", "--stop-time", "0.5"]),
     "stop time 0.5 must be finite and greater than the start time 1.0"),
    ("no-such-file", lambda t, f: t / "missing.ssp", "missing.ssp: no such file or folder"),
]


def _params():
    for case in CASES:
        marks = [pytest.mark.xfail(strict=True, reason=case[3])] if len(case) > 3 else []
        yield pytest.param(case[1], case[2], id=case[0], marks=marks)


@pytest.mark.parametrize("builder, text", list(_params()))
def test_bad_input_exit_2_one_line(tmp_path, fmus, cli, builder, text):
    built = builder(tmp_path, fmus)
    path, *extra = built if isinstance(built, tuple) else (built,)
    rc, out, err = cli("run", path, "--output-dir", tmp_path / "out", "--quiet", *extra)
    lines = err.strip().splitlines()
    errors = [ln for ln in lines if ln.startswith("cosim: error: ")]
    assert rc == 2, f"exit code {rc}; stderr:\n{err}"
    assert len(errors) == 1, f"one error line expected; stderr:\n{err}"
    assert "Traceback" not in err, err
    assert text in errors[0], f"{text!r} not in {errors[0]!r}"
    assert cli.leftovers() == [], "temporary folders left behind"


def test_binding_name_matching_nothing_is_ignored_with_a_warning(tmp_path, fmus, cli):
    """SSP 1.0 (ParameterBinding): names matching no variable are ignored."""
    path = _binding(tmp_path, fmus, [("nope", "Real", 1.0), ("k", "Real", 2.0)])
    rc, out, err = cli("run", path, "--output-dir", tmp_path / "out", "--quiet")
    assert rc == 0, err
    warned = [ln for ln in err.splitlines() if "'nope' matches no variable" in ln]
    assert len(warned) == 1 and warned[0].startswith("cosim: warning: "), err
    assert "of component gain; ignored" in warned[0]


def test_battery_size():
    assert len(CASES) >= 25, "the issue asks for at least 25 bad inputs"


def test_zip_slip_writes_nothing_outside(tmp_path, fmus, cli):
    path = _zip_slip(tmp_path, fmus)
    cli("run", path, "--output-dir", tmp_path / "out", "--quiet")
    assert not (tmp_path / "escaped.txt").exists()
    assert not (tmp_path.parent / "escaped.txt").exists()
