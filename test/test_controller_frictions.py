"""
svd_controller's operator-facing messages: retunes logged, bad profiles counted, refusals named.

Reference values: the contract (docs/interfaces.md and the developers' guide): every accepted
retune at INFO as ``name: old -> new`` in plain numbers; a profile with more missing lanes
than ``max_missing_fraction`` counted as rejected with its reason, the actuators held, no
numpy warning; a refused lambda names the limit it is below, and that limit is checked here
against the sampled loop itself (:func:`cd_design.design.robust_stability_mu_peak`: inf below
the nominal stability limit, >= 1 below the robust one). In process, calling the node's
callbacks directly.
"""

import re
import warnings

from cd_control.nodes.svd_controller import SvdControllerNode
from cd_core.model import load_model
from cd_core.ros import codec
from cd_core.weights import Weights
from cd_design.design import robust_stability_mu_peak
import numpy as np
import pytest
from rclpy.parameter import Parameter
from test_controller_node_order import design_dir  # noqa: F401, I100 - its fixture

pytestmark = pytest.mark.ros


@pytest.fixture
def node(harness, design_dir):  # noqa: F811 - the imported fixture
    """Return an svd_controller on the design file, started on zero positions."""
    controller = harness.add(SvdControllerNode(context=harness.context, parameter_overrides=[
        Parameter('design_file', value=design_dir)]))
    controller._on_positions(codec.to_msg(np.zeros(130), 'actuator'))
    return controller


def _set(node, **values):
    return node.set_parameters_atomically([Parameter(k, value=v) for k, v in values.items()])


def test_every_accepted_retune_is_logged_old_to_new_in_plain_numbers(node, capfd):
    """lambda, epsilon, the zones off control and the handling: each logged once, plainly."""
    capfd.readouterr()
    assert _set(node, **{'lambda': 600.0, 'epsilon': 0.2}).successful
    assert _set(node, actuators_off_control=[3, 17]).successful
    assert _set(node, constraint_handling='clipping').successful
    log = capfd.readouterr().err
    for line in ('lambda: 495.6 -> 600.0', 'epsilon: 0.12 -> 0.2',
                 'actuators_off_control: [] -> [3, 17]', 'zones off control: [3, 17]',
                 'constraint_handling: mode_space -> clipping'):
        assert log.count(line) == 1, (line, log)
    assert 'np.' not in log and 'array(' not in log


@pytest.mark.parametrize('missing', [650, 400])
def test_a_mostly_missing_profile_is_counted_held_and_raises_no_warning(node, capfd, missing):
    """All 650 lanes or 400 of them NaN (above 25 %): rejected with the count, setpoints held."""
    profile = np.full(650, 0.01)
    profile[:missing] = np.nan
    capfd.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter('error')  # any numpy RuntimeWarning fails the test
        node._on_profile(codec.to_msg(profile, 'sensor'))
    status = node.status()
    assert status['rejected_profiles'] == 1
    assert f'{missing} of 650 lanes missing' in status['last_rejection']
    assert status['state'].startswith('holding') and status['saturated'] == 0
    np.testing.assert_array_equal(node.last_step.setpoints, np.zeros(130))
    err = capfd.readouterr().err
    assert f'{missing} of 650 lanes missing' in err and 'RuntimeWarning' not in err
    assert (status['profile_2sigma'] is None) == (missing == 650)  # no valid lane: none


def test_a_few_missing_lanes_are_not_a_rejection(node):
    """100 of 650 lanes missing (below 25 %) is acted on, not counted."""
    profile = np.full(650, 0.01)
    profile[:100] = np.nan
    node._on_profile(codec.to_msg(profile, 'sensor'))
    assert node.status()['rejected_profiles'] == 0 and node.status()['state'] == 'running'


def _limit(reason, kind):
    found = re.search(rf'{kind} limit ([0-9.]+) s', reason)
    assert found, reason
    return float(found.group(1))


def test_a_refused_lambda_names_the_limit_it_is_below(node):
    """Below the nominal limit: that limit; between the two: the robust limit; both checked."""
    model, weights = load_model('paper_machine'), Weights()

    def mu(lambda_s):
        return robust_stability_mu_peak(lambda_s, model.theta_s, model.tau_s, weights, 'pi',
                                        sample_time_s=20.0)
    result = _set(node, **{'lambda': 1.0})
    assert not result.successful and result.reason.startswith('lambda 1 s is below')
    nominal = _limit(result.reason, 'nominal stability')
    # The limit printed to 0.1 s: unstable just below it, stable just above.
    assert mu(nominal - 0.2) == np.inf and mu(nominal + 0.2) < np.inf
    result = _set(node, **{'lambda': nominal + 1.0})
    assert not result.successful and 'not robustly stable' in result.reason
    robust = _limit(result.reason, 'robust-stability')
    assert mu(robust - 0.2) >= 1.0 > mu(robust + 0.2)
    assert node.get_parameter('lambda').value == 495.6
