"""adhesion: wheel-rail adhesion estimation from traction-motor signals (after Zhao 2013)."""

from adhesion.params import ParameterError, Rig, load_rig

__all__ = ["ParameterError", "Rig", "load_rig"]
__version__ = "0.1.0"
