"""studio: time waveform replication on vibration test rigs.

Design pipeline after Monsees & Scherpen (2001): a CasADi model of rig and specimen, a feed-forward drive
from optimal tracking / stable inversion, and a discrete-time output-based sliding-mode feedback whose
stability over a parameter box is certified and re-checked without a solver.
"""

__version__ = "0.1.0"
