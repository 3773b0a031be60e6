"""formation-cosim: the launcher, the command line and the analysis of runs.

Also home to the few numeric helpers that agents and plant share (``geometry``,
``integrate``) and to the error hierarchy (``errors``). Those modules import
nothing but the standard library and numpy, so the run-time packages may depend
on them without depending on the application layer.
"""

__version__ = "0.1.0"

from formation import fastpath as _fastpath  # noqa: F401 - first: which code the message path runs
