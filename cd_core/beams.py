"""The multi-beam names of the one model type, :mod:`cd_core.model`."""

from cd_core.model import (Beam, CdModel as BeamModel, load_model as load_beam_model,
                           Measurement, model_from_dict as beam_model_from_dict, Pair,
                           zone_positions)
from cd_core.model_parts import EDGE_PADDINGS

__all__ = ['Beam', 'BeamModel', 'EDGE_PADDINGS', 'Measurement', 'Pair', 'beam_model_from_dict',
           'load_beam_model', 'zone_positions']
