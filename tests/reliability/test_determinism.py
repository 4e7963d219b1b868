"""Two runs of the same archive give byte-identical CSVs."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent


def test_two_runs_byte_identical(tmp_path, cli):
    ssp = ROOT / "ssp" / "rpbc_backlash.ssp"
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        rc, _, err = cli("run", ssp, "--output-dir", out, "--quiet", "--stop-time", "0.5")
        assert rc == 0, err
        outs.append((out / "rpbc_backlash.csv").read_bytes())
    assert outs[0].count(b"\n") == 1002, "header + 1001 rows"
    assert outs[0] == outs[1]
