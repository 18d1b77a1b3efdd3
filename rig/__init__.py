"""flexrig bench side: backends, the 300 Hz loop, excitation, safety and recording."""

__version__ = "0.1.0"
