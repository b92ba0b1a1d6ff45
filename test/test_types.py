"""
mypy as a test beside flake8 and pep257 (issue 10): strict on the pure core, plain on the rest.

The strict list is every cd_core and cd_design module that does not import rclpy (checked below);
numpy's own stubs type the arrays. Packages without stubs (scipy, python-control,
slycot) are taken as Any (``ignore_missing_imports``), and imported modules outside a list are
followed silently, so each list is checked as a unit. The non-strict list holds modules that
touch rclpy, whose Python API is partly untyped.
"""

import ast
from pathlib import Path

from mypy import api
import pytest

ROOT = Path(__file__).resolve().parent.parent
#: Pure modules, checked with --strict.
STRICT = ['cd_control/svd/mode_metric.py', 'cd_control/svd/scaling.py',
          'cd_core/anti_windup.py', 'cd_core/ros/codec.py', 'cd_core/limits.py',
          'cd_core/compensation.py', 'cd_core/limit_checks.py',
          'cd_core/limit_projection.py', 'cd_core/mode_projection.py', 'cd_core/qp.py',
          'cd_core/lti.py', 'cd_core/lti_bank.py',
          'cd_core/fopdt.py', 'cd_core/health.py', 'cd_core/input_bounds.py', 'cd_core/mdcd.py',
          'cd_core/metrics.py', 'cd_core/model.py', 'cd_core/model_file.py',
          'cd_core/model_forms.py', 'cd_core/model_parts.py', 'cd_core/param_spec.py',
          'cd_core/profile_cleanup.py',
          'cd_core/weights.py',
          'cd_design/design.py', 'cd_design/design_files.py', 'cd_design/design_types.py',
          'cd_design/dfit.py',
          'cd_design/dk.py', 'cd_design/dk_discrete.py', 'cd_design/full_block.py',
          'cd_design/full_block_scales.py', 'cd_design/full_block_sweep.py',
          'cd_design/generalized_plant.py',
          'cd_design/frequency_grid.py', 'cd_design/golden.py', 'cd_design/harmonic.py',
          'cd_design/harmonic_tuning.py', 'cd_design/harmonic_worst.py', 'cd_design/hinf.py',
          'cd_design/method_names.py',
          'cd_design/methods.py', 'cd_design/mimo_benchmark.py', 'cd_design/mu.py',
          'cd_design/mu_lower.py',
          'cd_design/norms.py', 'cd_design/params.py', 'cd_design/plots.py',
          'cd_design/realization.py',
          'cd_design/sampled.py', 'cd_design/sampled_report.py', 'cd_design/sampled_tuning.py',
          'cd_design/sigma3.py', 'cd_design/stacked.py',
          'cd_design/siso.py', 'cd_design/svd.py', 'cd_design/tuning.py']
#: Modules that import rclpy or the simulator, checked without --strict.
PLAIN = ['cd_control/launch/demo.py', 'cd_control/launch/demo_loop.py', 'cd_core/ros/main.py',
         'cd_core/ros/params.py', 'cd_design/node.py', 'cd_plant_sim/exact_plant.py',
         'cd_plant_sim/perturbations.py', 'cd_plant_sim/simulator.py']
COMMON = ['--ignore-missing-imports', '--follow-imports=silent']
#: mypy's incremental cache, one per list (their options differ): a second run rechecks only
#: what changed since, the stubs of numpy and the standard library are read once.
CACHE = ROOT / 'build' / 'mypy_cache'


def imports_rclpy(path: Path) -> bool:
    """Return whether the module at ``path`` imports rclpy (any submodule)."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                 [node.module or ''] if isinstance(node, ast.ImportFrom) else [])
        if any(name.split('.')[0] == 'rclpy' for name in names):
            return True
    return False


def test_strict_list_covers_the_pure_core():
    """Every cd_core and cd_design module that does not import rclpy is in the strict list."""
    pure = [p.relative_to(ROOT).as_posix()
            for package in ('cd_core', 'cd_design') for p in sorted((ROOT / package).rglob('*.py'))
            if p.name != '__init__.py' and not imports_rclpy(p)]
    assert sorted(set(pure) - set(STRICT)) == []


@pytest.mark.parametrize('flags,modules', [(['--strict'], STRICT), ([], PLAIN)],
                         ids=['strict', 'plain'])
def test_mypy(flags, modules):
    """Check that mypy finds no error in the modules of the list."""
    cache = ['--cache-dir', str(CACHE / ('strict' if flags else 'plain'))]
    out, err, status = api.run(COMMON + cache + flags + [str(ROOT / m) for m in modules])
    assert status == 0, out + err


def test_continuous_system_is_refused_where_a_discrete_one_is_meant():
    """An Lti carries dt: the sampled loop refuses a continuous controller, and vice versa."""
    from cd_core.lti import Lti
    from cd_core.lti_bank import SisoBank
    from cd_core.weights import Weights
    from cd_design.dk_discrete import discrete_mode_loop, discrete_mu, discretize_controller
    from cd_design.generalized_plant import tustin_to_continuous
    import numpy as np

    # IMC-PI of eq. (31) for lambda = 495.6 s, tau = 31.98 s: k(s) = K_c (1 + 1/(tau s)).
    gain = 31.98 / 495.6
    pi_continuous = Lti([[0.0]], [[1.0]], [[gain / 31.98]], [[gain]])
    with pytest.raises(ValueError, match='continuous'):
        discrete_mu(pi_continuous, 120.0, 31.98, Weights(), 20.0, np.array([1e-3]))
    with pytest.raises(ValueError, match='continuous'):
        discrete_mode_loop(pi_continuous, 1.0, 120.0, 31.98, 20.0)
    with pytest.raises(ValueError, match='continuous'):
        tustin_to_continuous(pi_continuous)
    with pytest.raises(ValueError, match='discrete'):
        SisoBank(np.ones((1, 1, 1)), np.ones((1, 1)), np.ones((1, 1)), np.ones(1), 0.0)
    pi_discrete = discretize_controller(pi_continuous, 20.0)
    assert pi_discrete.dt == 20.0
    with pytest.raises(ValueError, match='discrete'):
        discretize_controller(pi_discrete, 20.0)
    with pytest.raises(ValueError, match='sampled at 20.0 s, not at 10'):
        discrete_mode_loop(pi_discrete, 1.0, 120.0, 31.98, 10.0)
    # The discrete PI is the exact sum x[k+1] = x[k] + T e[k] (pole z = 1, B = T): step invariant.
    np.testing.assert_allclose(pi_discrete.a, [[1.0]], atol=1e-15)
    np.testing.assert_allclose(pi_discrete.b * pi_discrete.c, [[20.0 * gain / 31.98]],
                               rtol=1e-12)
    assert np.abs(discrete_mode_loop(pi_discrete, 1.0, 120.0, 31.98, 20.0)).max() < 1.0
