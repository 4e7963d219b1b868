"""The optional C extensions cosim._loop (the master's inner loop) and cosim._csvtext
(the results CSV's text).

Everything else is declared in pyproject.toml.  Without a working C compiler
the install still succeeds and the master runs its interpreted loop; one line
says how to get the fast build.
"""

import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext
from setuptools.command.build_py import build_py

#: What runs instead of each extension where it was not built.
_FALLBACKS = {
    "prosthesis_rig_cosim._loop": "the compiled inner loop (cosim._loop) was not built ({}); "
                                  "the master runs its interpreted loop",
    "prosthesis_rig_cosim._csvtext": "the C formatter of the results CSV (cosim._csvtext) was "
                                     "not built ({}); the CSV is formatted in Python",
}
FAST_BUILD_HINT = ("cosim: {}. For the fast build install a C compiler and Python's headers "
                   "(e.g. apt-get install gcc python3-dev) and reinstall: pip install -e .")


def _hint(name, error):
    return FAST_BUILD_HINT.format(_FALLBACKS[name].format(_reason(error)))


class OptionalBuildExt(build_ext):
    """build_ext that reports a failed compile in one line per extension instead of
    failing the install."""

    def run(self):
        try:
            super().run()
        except Exception as e:  # no compiler at all: distutils raises before compiling
            for name in _FALLBACKS:
                print(_hint(name, e), file=sys.stderr)

    def build_extension(self, ext):
        try:
            super().build_extension(ext)
        except Exception as e:  # the compiler is there but fails
            print(_hint(ext.name, e), file=sys.stderr)


class BuildPy(build_py):
    """build_py without this file: the package cosim.rig.sources maps to the root folder."""

    def find_package_modules(self, package, package_dir):
        return [m for m in super().find_package_modules(package, package_dir)
                if not (package == "prosthesis_rig_cosim.rig.sources" and m[1] == "setup")]


def _reason(error):
    return (str(error).strip().splitlines() or [type(error).__name__])[-1]


setup(
    ext_modules=[
        Extension("prosthesis_rig_cosim._loop", ["cosim/_loop.c"], optional=True,
                  # the loop must round as the interpreted one: no fused multiply-add
                  extra_compile_args=["-O2", "-ffp-contract=off"]),
        # the results CSV's text (cosim/csvformat.py is the fallback)
        Extension("prosthesis_rig_cosim._csvtext", ["cosim/_csvtext.c"], optional=True,
                  extra_compile_args=["-O2"]),
    ],
    cmdclass={"build_ext": OptionalBuildExt, "build_py": BuildPy},
)
