"""Shared fixtures of the master's tests: test FMUs built once per session."""

import sys
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))  # ssd_writer
