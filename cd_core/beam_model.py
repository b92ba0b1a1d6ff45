"""The multi-beam names of the one model type, :mod:`cd_core.model`."""

from cd_core.model import Beam, CdModel as BeamModel, Measurement, Pair, zone_positions

__all__ = ['Beam', 'BeamModel', 'Measurement', 'Pair', 'zone_positions']
