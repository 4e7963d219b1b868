"""``cosim build`` and the build-before-run of our systems.

:func:`ensure_built` rebuilds the FMUs that are stale (:mod:`prosthesis_rig_cosim.rig.build`)
and repackages a scenario archive of ours that is missing or older than its
sources (:mod:`prosthesis_rig_cosim.rig.systems`); any other path is left alone.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from . import systems
from .commands import HelpFormatter, interruptible
from .build import build_all, compile_bytecode
from .locations import CACHE_NAME, locations

__all__ = ["ensure_built", "register"]


def ensure_built(ssp_path: Path | str, report=print) -> Path:
    """Build what ``cosim run ssp_path`` needs if it is one of this project's systems.

    FMUs are rebuilt when stale; an archive of ours (``prosthesis_rig_cosim.rig.systems.is_project_system``)
    is (re)packaged when missing or older than its sources; a topology SSD of ours
    (``ssp/rpbc.ssd``, ...) is run from an unpacked folder beside the FMUs
    (``<fmu dir>/../systems/<stem>``) holding it and the FMUs it names, with the
    FMUs' defaults and the SSD's own parameters only.  Any other path is returned
    unchanged.
    """
    ssp_path = Path(ssp_path)
    if systems.is_project_topology(ssp_path):
        fmus = build_all(report=report)
        return systems.unpack_topology(ssp_path, fmus, locations().fmu_dir.parent / "systems",
                                       report=report)
    if not systems.is_project_system(ssp_path):
        return ssp_path
    fmus = build_all(report=report)
    return systems.package(ssp_path, fmus, report=report)


def register(subparsers) -> None:
    """Add ``cosim build`` to an argparse subparsers object."""
    here = locations()
    parser = subparsers.add_parser(
        "build", help="build the FMUs (and the SSP archives) from the sources",
        description="Build every FMU script of fmus/ into an FMU and package the scenarios\n"
                    "of ssp/scenarios.json into <scenario>.ssp archives. Only missing or\n"
                    "stale artefacts are rebuilt unless --force is given. The Python\n"
                    "bytecode caches of the master and the components are written too.\n\n"
                    "Where the artefacts go (never into site-packages):\n"
                    "  running from a checkout: <checkout>/build/fmus and <checkout>/ssp;\n"
                    "  installed (pip install .): the sources are the package's data and the\n"
                    f"  artefacts go to $XDG_CACHE_HOME/{CACHE_NAME}/fmus and .../ssp\n"
                    "  (XDG_CACHE_HOME defaults to ~/.cache).\n"
                    f"Here: FMUs to {here.fmu_dir},\n      archives to {here.archive_dir}.",
        epilog="examples:\n  cosim build\n  cosim build --force --fmu-dir /tmp/fmus\n"
               "  cosim build --cross-check /tmp/cross-check",
        formatter_class=HelpFormatter)
    parser.add_argument("--fmu-dir", type=Path, default=None,
                        help=f"output folder for the FMUs (default: {here.fmu_dir})")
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
    compile_bytecode()
    if args.cross_check is not None:
        from .crosscheck import write_cross_check   # numpy and components: not for a run

        for folder in write_cross_check(args.cross_check, fmus):
            print(f"cross-check {folder}")
    if not args.fmus_only:
        systems.package_all(fmus, force=args.force, report=print)
    return 0
