"""The engine: one owner of timing, I/O, progress and interruption.

``runner`` runs the steps, ``monitor`` waits, reads and checks between them, ``interlocks`` holds
the interlock objects installed on an engine, ``progress`` what the display shows and the ETA.
"""

from bench.control.engine.interlocks import Interlock, Readings, Trip, default_interlocks
from bench.control.engine.monitor import Interrupted, Redo
from bench.control.engine.progress import Progress
from bench.control.engine.runner import Engine
from bench.control.steps import describe

__all__ = [
    "Engine",
    "Interlock",
    "Interrupted",
    "Progress",
    "Readings",
    "Redo",
    "Trip",
    "default_interlocks",
    "describe",
]
