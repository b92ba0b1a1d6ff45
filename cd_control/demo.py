"""
The ``demo`` executable: run a scenario of the paper machine and report the profile's 2-sigma.

Until the closed-loop scenarios land, ``demo --open-loop`` runs the paper machine open loop with
the streak disturbance of Fig. 6 and prints 2-sigma once a simulated minute.
"""

import argparse
import sys
from typing import List, Optional

from cd_plant_sim.metrics import two_sigma
from cd_plant_sim.model import load_model, ModelError
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig, SimulatorError

__all__ = ['main', 'run_open_loop']


def run_open_loop(minutes: float, model_name: str = 'paper_machine',
                  sample_time_s: float = 20.0) -> List[tuple]:
    """
    Run the plant open loop (actuators at 0) with the streak disturbance.

    Returns
    -------
    list of (float, float)
        (simulated time in minutes, profile 2-sigma in lbs), one pair per sample.

    """
    sim = PlantSimulator(load_model(model_name), SimulatorConfig(sample_time_s=sample_time_s))
    history = [(0.0, two_sigma(sim.profile()))]
    while sim.time_s < minutes * 60.0 - 1e-9:
        sim.hold()
        history.append((sim.time_s / 60.0, two_sigma(sim.profile())))
    return history


def main(argv: Optional[List[str]] = None) -> int:
    """Parse the command line, run the demo and print the result."""
    parser = argparse.ArgumentParser(prog='demo', description=__doc__.strip().splitlines()[0])
    parser.add_argument('--open-loop', action='store_true', required=True,
                        help='run without a controller (the only mode so far)')
    parser.add_argument('--minutes', type=float, default=10.0, help='simulated minutes')
    parser.add_argument('--model', default='paper_machine', help='model name or YAML path')
    args = parser.parse_args(argv)
    if not args.minutes > 0:
        parser.error('--minutes must be positive')
    try:
        history = run_open_loop(args.minutes, args.model)
    except (ModelError, SimulatorError) as err:
        print(f'demo: {err}', file=sys.stderr)
        return 2
    print(f'Paper machine, open loop, streak disturbance, {args.minutes:g} simulated minutes')
    print(' t [min]   2-sigma [lbs]')
    for t_min, sigma2 in history:
        if abs(t_min - round(t_min)) < 1e-9:
            print(f'{t_min:8.1f}   {sigma2:.4f}')
    print(f'open-loop profile 2-sigma: {history[-1][1]:.4f} lbs')
    return 0


if __name__ == '__main__':
    sys.exit(main())
