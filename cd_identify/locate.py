"""
Where each bumped actuator's response lies on the sheet, found from the responses alone.

Input: the nonparametric responses H (m x q) of the q excitation groups and their standard
errors (:mod:`cd_identify.identify`). Each column is smoothed with a Gaussian of half an
actuator pitch (m / n lanes): a symmetric kernel keeps the centre of a symmetric response
where it is and merges a divergent response's twin lobes into one. The peaks of the group's
own sign that stand above the smoothed noise (z of :data:`PEAK_Z`) and lie at least half the
group's smallest gap apart are its responses; a parabola through the three lanes around each
gives the centre to a fraction of a lane.

Assignment of peaks to the group's actuators, which lie in increasing order across the sheet:

- as many peaks as actuators: in order (no prior needed);
- otherwise each peak goes to the actuator whose reference centre is nearest (one peak per
  actuator, the highest kept). The reference is the linear mapping through the centres of the
  groups assigned in order, else the prior: the given mapping, the uniform mapping between the
  given sheet edges, or the uniform mapping over the scan.

An actuator without a peak keeps its reference centre (the spatial fit's significance test then
reports it). The spatial fit (:mod:`cd_identify.spatial`) refines every centre found here.
Nothing here imports rclpy.
"""

from dataclasses import dataclass, field
from typing import List, Sequence, Tuple

import numpy as np
from scipy import ndimage, signal

__all__ = ['LocatedCentres', 'PEAK_Z', 'locate_centres', 'uniform_between']

#: Height a smoothed peak needs, in standard errors of the smoothed response, to count.
PEAK_Z = 5.0


@dataclass
class LocatedCentres:
    """
    Centres found from the data.

    Attributes
    ----------
    centres : numpy.ndarray
        (n,) centre lanes: located for the actuators in ``located``, reference elsewhere.
    located : numpy.ndarray
        Indices of the actuators whose peak was found.
    notes : list of str
        Groups whose peaks did not match their actuators one to one, in words.

    """

    centres: np.ndarray
    located: np.ndarray
    notes: List[str] = field(default_factory=list)


def uniform_between(n_actuators: int, first_lane: float, last_lane: float) -> np.ndarray:
    """Return the uniform mapping of n zones over lanes first..last (inclusive, 0-based)."""
    spacing = (last_lane - first_lane + 1.0) / n_actuators
    return first_lane + (spacing - 1.0) / 2.0 + spacing * np.arange(n_actuators)


def _peaks(column: np.ndarray, se: float, sigma: float, min_gap: float, count: int
           ) -> Tuple[np.ndarray, np.ndarray]:
    """Return the sub-lane positions and heights of up to ``count`` peaks, by lane."""
    smooth = ndimage.gaussian_filter1d(column, sigma, mode='constant')
    impulse = np.zeros(int(8 * sigma) + 1)
    impulse[impulse.size // 2] = 1.0
    kernel = ndimage.gaussian_filter1d(impulse, sigma, mode='constant')
    noise = se * float(np.linalg.norm(kernel))
    sign = 1.0 if smooth[int(np.argmax(np.abs(smooth)))] >= 0 else -1.0
    found, props = signal.find_peaks(sign * smooth, height=PEAK_Z * noise,
                                     distance=max(1.0, min_gap))
    keep = np.sort(found[np.argsort(props['peak_heights'])[::-1][:count]])
    inner = (keep > 0) & (keep < column.size - 1)
    left, mid, right = (sign * smooth[np.clip(keep + d, 0, column.size - 1)]
                        for d in (-1, 0, 1))
    curvature = left - 2.0 * mid + right
    shift = np.where(inner & (curvature < 0),
                     0.5 * (left - right) / np.where(curvature < 0, curvature, -1.0), 0.0)
    return keep + np.clip(shift, -0.5, 0.5), mid


def _nearest(actuators: np.ndarray, reference: np.ndarray, positions: np.ndarray,
             heights: np.ndarray) -> dict:
    """Return {actuator: position}, each peak to the nearest reference, highest kept."""
    chosen: dict = {}
    for p in np.argsort(heights)[::-1]:
        j = int(actuators[int(np.argmin(np.abs(reference[actuators] - positions[p])))])
        chosen.setdefault(j, float(positions[p]))
    return chosen


def locate_centres(responses: np.ndarray, response_se: np.ndarray,
                   groups: Sequence[np.ndarray], prior: np.ndarray,
                   prior_given: bool = False) -> LocatedCentres:
    """
    Locate the response centre of every bumped actuator (see the module docstring).

    Parameters
    ----------
    responses, response_se : numpy.ndarray
        H (m x q) and the standard error of each column (q,).
    groups : sequence of numpy.ndarray
        The actuators of each excitation group.
    prior : numpy.ndarray
        Reference centres of all n actuators (the given prior, the uniform mapping between the
        sheet edges, or over the scan).
    prior_given : bool
        The prior is a mapping someone measured: peaks go to the nearest prior centre even
        when a group's peaks match its actuators one to one.

    """
    n, m = prior.size, responses.shape[0]
    sigma = 0.5 * m / n
    found: dict = {}
    pending = []
    for g, group in enumerate(groups):
        group = np.sort(np.asarray(group))
        gap = float(np.min(np.diff(group))) if group.size > 1 else float(n)
        positions, heights = _peaks(responses[:, g], float(response_se[g]), sigma,
                                    0.5 * gap * m / n, group.size)
        if positions.size == group.size and not prior_given:
            found.update(zip(group.tolist(), positions.tolist()))
        else:
            pending.append((group, positions, heights))
    reference = np.asarray(prior, dtype=float)
    if len(found) >= 2 and not prior_given:
        index = np.array(sorted(found))
        slope, intercept = np.polyfit(index, [found[j] for j in index], 1)
        reference = intercept + slope * np.arange(n)
    notes = []
    for group, positions, heights in pending:
        chosen = _nearest(group, reference, positions, heights)
        found.update(chosen)
        if not prior_given:
            notes.append(f'centres: the group of actuators {group.tolist()[:8]} shows '
                         f'{positions.size} peaks for {group.size} actuators; peaks assigned to '
                         'the nearest reference centre')
    centres = reference.copy()
    located = np.array(sorted(found), dtype=int)
    centres[located] = [found[j] for j in located]
    return LocatedCentres(centres, located, notes)
