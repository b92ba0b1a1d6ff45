"""
How long the SVD loop with epsilon > 0 takes to reach the predicted steady state (issue 15).

Not a speed benchmark (``run_all`` runs only ``bench_*.py``): a measurement. On the two-beam
case of ``test/beam_cases.py`` (IMC-PI, lambda 60 s, T 30 s) it runs the closed loop sample by
sample for each epsilon (5, 10, 20 % of sigma_max) and projection and prints the predicted and
final 2-sigma and the last sample at which the loop was 2 % and 0.5 % away from the
prediction, and how far its setpoints are from the predicted ones (actuator units). Run:
``PYTHONPATH=.:test python bench/epsilon_convergence.py [SAMPLES]`` (20,000: about 2 minutes).
"""

import sys

from beam_cases import case_model, case_profile, controller
from cd_control.predict.steady_state import predict
from cd_design.stacked import stacked_problem
import numpy as np


def main(samples: int) -> None:
    """Print one line per (epsilon, projection)."""
    model = case_model('two_beams')
    problem = stacked_problem(model)
    profile, u0 = case_profile(model)
    sheet = model.on_sheet()
    w_y, w_u, gain = problem.output_scale, problem.input_scale, problem.gain
    disturbance = profile - gain @ u0
    for fraction in (0.05, 0.10, 0.20):
        epsilon = fraction * float(problem.svd.sigma[0])
        for metric, strategy in (('euclidean', 'svd_clipping'), ('modes', 'svd_constrained')):
            prediction = predict(problem, profile, u0, strategy, epsilon=epsilon)
            predicted = 2 * np.std(prediction.profile[sheet])
            ctl = controller(problem, metric, epsilon)
            ctl.set_target(w_y * problem.target)
            ctl.start(w_u * u0)
            u, outside = u0.copy(), {0.02: 0, 0.005: 0}
            for k in range(1, samples + 1):
                u = ctl.update(w_y * (disturbance + gain @ u)).setpoints / w_u  # static plant
                final = 2 * np.std((disturbance + gain @ u)[sheet])
                error = final / predicted - 1
                outside = {tol: k if abs(error) >= tol else last
                           for tol, last in outside.items()}
            print(f'epsilon {fraction:.0%} {strategy}: predicted {predicted:.5f}, after '
                  f'{samples} samples {final:.5f} ({error:+.2%}); last sample off by 2 %: '
                  f'{outside[0.02]}, by 0.5 %: {outside[0.005]}; setpoints up to '
                  f'{np.max(np.abs(u - prediction.setpoints)):.1f} apart', flush=True)


if __name__ == '__main__':
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20000)
