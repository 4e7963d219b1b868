"""``cosim build`` and the build-before-run of our systems.

:func:`ensure_built` rebuilds the FMUs that are stale (:mod:`cosim.rig.build`)
and repackages a scenario archive of ours that is missing or older than its
sources (:mod:`cosim.rig.systems`); any other path is left alone.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from . import systems
from .commands import HelpFormatter, interruptible
from .build import build_all
from .crosscheck import write_cross_check

__all__ = ["ensure_built", "register"]


def ensure_built(ssp_path: Path | str, report=print) -> Path:
    """Build what ``cosim run ssp_path`` needs if it is one of this project's systems.

    FMUs are rebuilt when stale; an archive under this project's ``ssp/`` whose
    system source is known is (re)packaged when missing or older than its
    sources.  Any other path is returned unchanged.
    """
    ssp_path = Path(ssp_path)
    if not systems.is_project_system(ssp_path):
        return ssp_path
    fmus = build_all(report=report)
    return systems.package(ssp_path, fmus, report=report)


def register(subparsers) -> None:
    """Add ``cosim build`` to an argparse subparsers object."""
    parser = subparsers.add_parser(
        "build", help="build the FMUs (and the SSP archives) from the sources",
        description="Build every FMU in fmus/ into build/fmus/ and package the "
                    "systems of ssp/ into ssp/*.ssp. Only missing or stale "
                    "artefacts are rebuilt unless --force is given.",
        epilog="examples:\n  cosim build\n  cosim build --force --fmu-dir /tmp/fmus\n"
               "  cosim build --cross-check /tmp/cross-check",
        formatter_class=HelpFormatter)
    parser.add_argument("--fmu-dir", type=Path, default=None,
                        help="output folder for the FMUs (default: build/fmus)")
    parser.add_argument("--force", action="store_true", help="rebuild everything")
    parser.add_argument("--fmus-only", action="store_true",
                        help="build the FMUs but not the SSP archives")
    parser.add_argument("--cross-check", type=Path, default=None, metavar="DIR",
                        help="also write the FMUs in the FMI Cross-Check layout under DIR "
                             "(with reference results, see `cosim crosscheck`; default: not written)")
    parser.set_defaults(handler=_run_build)


@interruptible("artefacts built so far are kept")
def _run_build(args) -> int:
    fmus = build_all(args.fmu_dir, force=args.force)
    if args.cross_check is not None:
        for folder in write_cross_check(args.cross_check, fmus):
            print(f"cross-check {folder}")
    if not args.fmus_only:
        systems.package_all(fmus, force=args.force, report=print)
    return 0
