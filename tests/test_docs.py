"""README.md and docs/ quote only commands and options that exist, and link only to files
that exist.

Every ``cosim COMMAND ...`` in a code block or an inline code span must name a
command, and every ``--option`` after it must be in that command's ``--help``;
an ``--option`` quoted on its own must belong to some ``cosim`` command (or be
one of the other tools' options listed below). Every relative link must
resolve to a file, and its ``#anchor`` to a heading of that file.
"""

from __future__ import annotations

import re
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import pytest

from prosthesis_rig_cosim.cli import main

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

#: Options the pages quote that belong to other tools, with the tool.
FOREIGN_OPTIONS = {
    "--enable-shared": "CPython's configure (a shared libpython for C hosts)",
    "--interface-type": "fmusim",
    "--force-reinstall": "pip install",
    "--no-deps": "pip install and pip download",
}

#: The README's set-up commands (kept as they are: .ci/run runs the second's tests).
MAIN_JOB = ("python3 -m venv .venv && . .venv/bin/activate && pip install -e . && "
            "cosim run ssp/rpbc_backlash.ssp")
TEST_SETUP = ("python3 -m venv .venv && . .venv/bin/activate && pip install -e '.[test]' && "
              "python -m pytest")

_FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
_INLINE = re.compile(r"`([^`\n]+)`")
_COMMAND = re.compile(r"(?<![\w.-])cosim((?:\s+--\w[\w-]*)*)\s+([a-z][a-z-]*)(.*)")
_OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
_BENCHMARK = re.compile(r"(?<![\w/.-])python3?\s+benchmarks/([\w-]+\.py)(.*)")
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
_SHELL_CODE = {"sh", "bash", "console", "shell", ""}


def _name(page: Path) -> str:
    return page.relative_to(ROOT).as_posix()


def _code(page: Path) -> list[str]:
    """The shell code lines and the inline code spans of a page (not TOML, Python, text)."""
    text = page.read_text()
    pieces = []
    for lang, body in _FENCE.findall(text):
        if lang in _SHELL_CODE:
            pieces.extend(body.splitlines())
    prose = _FENCE.sub("", text)
    pieces.extend(_INLINE.findall(prose))
    return pieces


def _commands_of(piece: str) -> list[str]:
    """The commands of a line of code: split at ``&&``, ``||``, ``|``, ``;`` and comments."""
    return re.split(r"&&|\|\||[|;]|\s#\s", piece)


def _has_option(text: str, option: str) -> bool:
    """True if a help text names `option` (not as part of a longer one)."""
    return re.search(rf"(?<![\w-]){re.escape(option)}(?![\w-])", text) is not None


def _invocations(piece: str) -> list[tuple[str, list[str]]]:
    """``(command, options)`` of each ``cosim COMMAND ...`` in a line of code."""
    found = []
    for part in _commands_of(piece):
        match = _COMMAND.search(part)
        if not match:
            continue
        command, rest = match.group(2), match.group(3)
        rest = rest.split(" -- ")[0] if command == "env" else rest   # TOOL's own arguments
        found.append((command, _OPTION.findall(rest)))
    return found


def _benchmark_invocations(piece: str) -> list[tuple[str, list[str]]]:
    """``(script, options)`` of each ``python benchmarks/SCRIPT.py ...`` in a line of code."""
    found = []
    for part in _commands_of(piece):
        match = _BENCHMARK.search(part)
        if match:
            found.append((match.group(1), _OPTION.findall(match.group(2))))
    return found


def _quoted():
    """Every (page, command, options), every (page, benchmark script, options) and every
    (page, lone option) the pages quote."""
    invocations, scripts, lone = [], [], []
    for page in PAGES:
        for piece in _code(page):
            calls = _invocations(piece)
            invocations.extend((_name(page), c, o) for c, o in calls)
            runs = _benchmark_invocations(piece)
            scripts.extend((_name(page), b, o) for b, o in runs)
            if not calls and not runs and "cosim env --" not in piece:
                lone.extend((_name(page), o) for o in _OPTION.findall(piece))
    return invocations, scripts, lone


@lru_cache(maxsize=None)
def _help(command: str | None) -> str | None:
    """``cosim COMMAND --help`` (``cosim --help`` for None); None if the command is unknown."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(([command] if command else []) + ["--help"])
    return out.getvalue() if code == 0 and "usage: cosim" in out.getvalue() else None


def _commands() -> set[str]:
    text = _help(None)
    block = text.split("positional arguments:", 1)[1].split("options:", 1)[0]
    return set(re.findall(r"^    ([a-z][a-z-]*)", block, re.M))


INVOCATIONS, BENCHMARK_RUNS, LONE_OPTIONS = _quoted()


def test_the_pages_quote_commands():
    assert {command for _, command, _ in INVOCATIONS} >= {"run", "report", "sweep", "identify",
                                                          "build", "env"}, "the parser finds them"


@pytest.mark.parametrize("page, command, options", INVOCATIONS,
                         ids=[f"{p}:cosim {c}" for p, c, _ in INVOCATIONS])
def test_every_quoted_command_and_its_options_exist(page, command, options):
    assert command in _commands(), f"{page} quotes `cosim {command}`, which is no command"
    text = _help(command)
    missing = [o for o in options if not _has_option(text, o)]
    assert not missing, f"{page}: `cosim {command}` has no option {', '.join(missing)}"


@lru_cache(maxsize=None)
def _benchmark_help(script: str) -> str:
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), "--help"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, f"benchmarks/{script} --help failed:\n{run.stderr}"
    return run.stdout


@pytest.mark.parametrize("page, script, options", sorted(set(
    (p, s, tuple(o)) for p, s, o in BENCHMARK_RUNS)), ids=lambda v: str(v))
def test_every_quoted_benchmark_and_its_options_exist(page, script, options):
    assert (ROOT / "benchmarks" / script).is_file(), f"{page} quotes benchmarks/{script}"
    text = _benchmark_help(script)
    missing = [o for o in options if not _has_option(text, o)]
    assert not missing, f"{page}: benchmarks/{script} has no option {', '.join(missing)}"


def test_every_option_quoted_alone_belongs_to_some_command():
    everything = "\n".join(_help(c) for c in sorted(_commands())) + _help(None)
    unknown = sorted({(page, o) for page, o in LONE_OPTIONS
                      if o not in FOREIGN_OPTIONS
                      and not _has_option(everything, o)})
    assert not unknown, f"options no command has: {unknown}"


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    return {_slug(h) for h in re.findall(r"^#+ (.+)$", _FENCE.sub("", page.read_text()), re.M)}


def _links():
    for page in PAGES:
        for target in _LINK.findall(_FENCE.sub("", page.read_text())):
            if not re.match(r"^[a-z]+:", target):
                yield _name(page), target


LINKS = sorted(set(_links()))


@pytest.mark.parametrize("page, target", LINKS, ids=[f"{p}->{t}" for p, t in LINKS])
def test_every_relative_link_resolves(page, target):
    path, _, anchor = target.partition("#")
    resolved = ((ROOT / page).parent / path).resolve() if path else ROOT / page
    assert resolved.exists(), f"{page} links to {target}, which does not exist"
    if anchor:
        assert anchor in _anchors(resolved), f"{page} links to {target}: no such heading"


def test_the_docs_index_links_every_page_of_docs():
    index = (ROOT / "docs" / "README.md").read_text()
    unlinked = [p.name for p in PAGES[1:] if p.name != "README.md" and f"]({p.name})" not in index]
    assert not unlinked, f"docs/README.md does not link {unlinked}"


def test_the_readme_keeps_its_set_up_commands_and_ci_runs_its_test_command():
    readme = (ROOT / "README.md").read_text()
    assert MAIN_JOB in readme and TEST_SETUP in readme
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert "python -m pip install -e '.[test]'" in ci
    assert TEST_SETUP.rsplit("&& ", 1)[1] in ci, ".ci/run runs exactly the README's test command"


def test_the_readme_is_short():
    lines = (ROOT / "README.md").read_text().count("\n")
    assert lines <= 250, f"README.md has {lines} lines; reference material belongs in docs/"
