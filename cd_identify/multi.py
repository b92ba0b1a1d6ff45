"""
Several beams and measurements from one bump test: every (measurement, beam) pair identified.

The test bumps one beam at a time (any plan of :mod:`cd_identify.experiment` on each beam in
turn), every measurement recorded throughout. Each beam's segment of the record runs from a few
samples before its first move (:data:`LEAD_SAMPLES`, not before the previous beam's last move)
to the next beam's first move, so it holds that beam's bumps and their settling only; two beams
moving at once is refused. On each segment every measurement is identified against that beam
alone (:func:`cd_identify.identify.identify`): its own dead time and time constant, response,
mapping onto the measurement's bins and gains.

A closed-loop test, every beam dithered at once under a controller, is
:mod:`cd_identify.closed_loop`'s.

A pair is ``response: none`` when no bumped zone's window holds more energy than the noise
would: the chi-square test of :mod:`cd_identify.spatial` (p = 1e-6 per window, on the
standard-error-scaled responses). The result writes the
multi-beam model file of :mod:`cd_core.model_file` (mappings in bins, ``edge_padding: none``:
the identified responses are what the scanner saw at the edges; a ``none`` pair without
dynamics). Nothing here imports rclpy.
"""

from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Tuple

from cd_identify.data import ExperimentData, IdentifyError, NoResponse
from cd_identify.identify import Identification, identify, IdentifyOptions, yaml_ready
import numpy as np

__all__ = ['LEAD_SAMPLES', 'MultiIdentification', 'PairResult', 'beam_segments',
           'identify_beams']

#: Samples at rest kept before a beam's first move (the reference of its deviations).
LEAD_SAMPLES = 3
#: Keys of a single-beam mapping renamed for a multi-beam file (lanes are bins there).
_BIN_KEYS = {'first_centre_lane': 'first_centre_bin', 'last_centre_lane': 'last_centre_bin'}


@dataclass
class PairResult:
    """
    One (measurement, beam) pair.

    Attributes
    ----------
    measurement, beam : str
        Names.
    samples : tuple of int
        The beam's segment of the record, [start, stop).
    ident : Identification or None
        The identification; None for ``response: none``.
    reason : str
        Why the pair is ``none`` (the test's message), '' otherwise.

    """

    measurement: str
    beam: str
    samples: Tuple[int, int]
    ident: Optional[Identification]
    reason: str = ''

    def entry(self) -> Dict[str, Any]:
        """Return the pair's ``responses`` entry of a multi-beam model file."""
        if self.ident is None:
            return {'measurement': self.measurement, 'beam': self.beam, 'response': 'none'}
        single = self.ident.model_dict()
        mapping = {_BIN_KEYS.get(k, k): v for k, v in single['actuator_centres'].items()}
        return {'measurement': self.measurement, 'beam': self.beam,
                'response': single['response'], 'mapping': mapping,
                'gain_profile': single['gain_profile']['values'], 'edge_padding': 'none',
                'dynamics': single['dynamics']}


@dataclass
class MultiIdentification:
    """Every pair of a multi-beam bump test, and the sizes and units of beams and measurements."""

    name: str
    sample_time_s: float
    beams: Dict[str, int]
    measurements: Dict[str, int]
    pairs: List[PairResult]
    units: Dict[str, str] = field(default_factory=dict)

    def pair(self, measurement: str, beam: str) -> PairResult:
        """Return the result of one pair."""
        return next(p for p in self.pairs if (p.measurement, p.beam) == (measurement, beam))

    def model_dict(self) -> Dict[str, Any]:
        """Return the multi-beam model file content (YAML-ready)."""
        return yaml_ready({
            'name': self.name,
            'beams': [{'name': b, 'n_zones': n, 'units': self.units.get(b, '')}
                      for b, n in self.beams.items()],
            'measurements': [{'name': m, 'n_bins': n, 'units': self.units.get(m, '')}
                             for m, n in self.measurements.items()],
            'responses': [p.entry() for p in self.pairs]})


def beam_segments(inputs: Mapping[str, np.ndarray]) -> Dict[str, Tuple[int, int]]:
    """
    Return each beam's segment [start, stop) of a one-beam-at-a-time bump test.

    Raises
    ------
    IdentifyError
        When a beam never moves, or two beams move at the same time.

    """
    moves = {}
    for beam, u in inputs.items():
        moved = np.flatnonzero(np.any(u != u[0], axis=1))
        if moved.size == 0:
            raise IdentifyError(f"beam '{beam}' never moved: no excitation to identify its "
                                'pairs from')
        moves[beam] = (int(moved[0]), int(moved[-1]))
    order = sorted(moves, key=lambda b: moves[b][0])
    segments = {}
    for i, beam in enumerate(order):
        first, last = moves[beam]
        previous = moves[order[i - 1]][1] + 1 if i else 0
        if i and first < previous:
            raise IdentifyError(f"beams '{order[i - 1]}' and '{beam}' move at the same time "
                                f'(samples {first}..{previous - 1}); bump one beam at a time')
        stop = moves[order[i + 1]][0] if i + 1 < len(order) else len(inputs[beam])
        segments[beam] = (max(previous, first - LEAD_SAMPLES), stop)
    return segments


def identify_beams(profiles: Mapping[str, np.ndarray], inputs: Mapping[str, np.ndarray],
                   sample_time_s: float, options: Optional[IdentifyOptions] = None,
                   name: str = 'identified') -> MultiIdentification:
    """
    Identify every (measurement, beam) pair of a one-beam-at-a-time bump test.

    Parameters
    ----------
    profiles : mapping of str to numpy.ndarray
        Per measurement, its profiles (N x bins).
    inputs : mapping of str to numpy.ndarray
        Per beam, its zones' inputs (N x zones), on the same samples.
    sample_time_s : float
        T (s).
    options : IdentifyOptions or None
        Used for every pair (its prior, if any, must fit every pair: usually leave it None).
    name : str
        Model name.

    Raises
    ------
    IdentifyError
        When a segment cannot be identified for another reason than no response (the message
        names the pair).

    """
    options = options or IdentifyOptions()
    segments = beam_segments(inputs)
    pairs = []
    for meas, y in profiles.items():
        for beam, u in inputs.items():
            start, stop = segments[beam]
            try:
                data = ExperimentData(y[start:stop], u[start:stop], sample_time_s)
                pairs.append(PairResult(meas, beam, (start, stop), identify(data, options)))
            except NoResponse as err:
                pairs.append(PairResult(meas, beam, (start, stop), None, str(err)))
            except IdentifyError as err:
                raise IdentifyError(f'pair {meas}/{beam}: {err}') from err
    return MultiIdentification(name, sample_time_s, {b: u.shape[1] for b, u in inputs.items()},
                               {m: y.shape[1] for m, y in profiles.items()}, pairs)
