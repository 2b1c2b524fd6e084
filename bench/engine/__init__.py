"""The engine: one owner of timing, I/O, progress and interruption.

``runner`` runs the steps, ``monitor`` waits, reads and checks between them, ``interlocks`` holds
the interlock objects installed on an engine, ``progress`` what the display shows and the ETA.
"""

from bench.engine.interlocks import Interlock, Readings, Trip, default_interlocks
from bench.engine.monitor import Interrupted, Redo
from bench.engine.progress import Progress
from bench.engine.runner import Engine
from bench.steps import describe

__all__ = ["Engine", "Interlock", "Interrupted", "Progress", "Readings", "Redo", "Trip", "default_interlocks",
           "describe"]
