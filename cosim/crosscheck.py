"""FMI Cross-Check artefacts for the built FMUs: ``cosim crosscheck DIR``.

The FMI Cross-Check (``modelica/fmi-cross-check``, ``FMI-CROSS-CHECK-RULES.md``)
publishes each exported FMU as::

    fmus/2.0/cs/linux64/prosthesis-rig-cosim/<version>/<Model>/
        <Model>.fmu        the FMU
        <Model>_in.csv     input signals (only if the FMU has inputs)
        <Model>_ref.csv    reference outputs (at most 10 variables)
        <Model>_ref.opt    StartTime, StopTime, StepSize, RelTol
        README.md          what the model is and how the files were made

CSV rules followed here: comma separator, every name in the header in double
quotes, time in the first column and strictly increasing, Booleans as 0 and 1,
values with 17 significant digits, each file at most 1 MB.

The input signal (:func:`input_signal`) is deterministic: each Real input is
its start value plus a sine of an amplitude chosen by its unit, a frequency of
``1 Hz`` and a phase that differs per input.  It is sampled at every
communication point; an importer interpolates it linearly (the Cross-Check
convention), which at the communication points gives exactly the samples.
The reference is a run of the FMU through ``fmpy.simulate_fmu`` with that
input read back from ``<Model>_in.csv``, over the FMU's DefaultExperiment
step (at most :data:`MAX_ROWS` rows).
"""

from __future__ import annotations

import argparse
import csv
import math
import shutil
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

__all__ = [
    "TOOL_NAME",
    "MAX_ROWS",
    "MAX_REF_VARIABLES",
    "MAX_CSV_BYTES",
    "REL_TOL",
    "input_signal",
    "model_folder",
    "write_cross_check",
    "read_cross_check_csv",
    "register",
]

#: The exporting tool's folder name in the Cross-Check tree.
TOOL_NAME = "prosthesis-rig-cosim"
#: Most rows (communication points) in a reference; the stop time is cut to fit.
MAX_ROWS = 2001
#: The Cross-Check limit on variables in ``_ref.csv`` (time not counted).
MAX_REF_VARIABLES = 10
#: The Cross-Check limit on each CSV file.
MAX_CSV_BYTES = 1_000_000
#: Relative tolerance written to ``_ref.opt`` (used to compare with the reference).
REL_TOL = 1e-6

_DEFAULT_STOP = 1.0
_DEFAULT_STEP = 5e-4
_SIGNAL_FREQUENCY = 1.0  # Hz
#: Input sine amplitude per unit: small enough to keep every model in its range.
_AMPLITUDES = {"V": 2.0, "N": 50.0, "N.m": 5.0, "m": 0.01, "m/s": 0.05, "m/s2": 0.5,
               "rad": 0.1, "rad/s": 0.5, "rad/s2": 2.0}


def input_signal(unit: str, start: float, index: int, t: np.ndarray) -> np.ndarray:
    """The deterministic test signal of the ``index``-th Real input.

    Parameters
    ----------
    unit : str
        The input's unit (picks the amplitude; unknown units get 0.1).
    start : float
        The input's start value, about which the sine oscillates.
    index : int
        Position among the FMU's inputs (sets the phase, ``index * pi / 3``).
    t : ndarray
        Times in s, 1-D.

    Returns
    -------
    ndarray
        ``start + A * sin(2 pi f t + index pi / 3)``, same shape as ``t``.
    """
    amplitude = _AMPLITUDES.get(unit or "", 0.1)
    t = np.asarray(t, dtype=float)
    return start + amplitude * np.sin(2.0 * math.pi * _SIGNAL_FREQUENCY * t + index * math.pi / 3.0)
