"""
Start-up imports: each executable's ``--help`` and its module's import, against ``import rclpy``.

Run as ``python bench/bench_startup_imports.py [--runs N]`` (``make bench``). For each node
executable, in a fresh interpreter each time, medians of N runs (default 5):

- ``--help``: the wall time of ``python -m MODULE --help`` (process start to exit), the time a
  user waits for the help and the floor of a node's start before rclpy init;
- import: the module's cumulative import time as ``python -X importtime -c 'import MODULE'``
  reports it, and which of the heavy packages (scipy's submodules, matplotlib, python-control)
  that import loads.

Both as ratios to the same measures of ``import rclpy`` (every node imports it), run in
turn with the others so that the shared machine's load falls on all alike.
"""

import argparse
import os
from pathlib import Path
import re
import statistics
import subprocess
import sys
import time
from typing import Dict, List, Tuple

ROOT = Path(__file__).resolve().parent.parent
#: executable name -> module (the console scripts of setup.py).
EXECUTABLES = {
    'svd_controller': 'cd_control.nodes.svd_controller',
    'mpc_controller': 'cd_control.nodes.mpc_controller',
    'plant_sim': 'cd_plant_sim.node',
    'design': 'cd_design.node',
    'cd_monitor': 'cd_control.nodes.cd_monitor',
    'record': 'cd_control.nodes.record',
    'bump_test': 'cd_control.nodes.bump_test',
    'bringup': 'cd_control.launch.bringup',
}
#: Packages whose import at start is worth naming (top-level or the scipy parts).
HEAVY = ('scipy.linalg', 'scipy.sparse', 'scipy.signal', 'scipy.optimize', 'matplotlib',
         'control', 'slycot')
_LINE = re.compile(r'import time:\s+\d+ \|\s+(\d+) \|(\s*)(\S+)')


def _env() -> Dict[str, str]:
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT), env.get('PYTHONPATH', '')])
    return env


def help_s(module: str) -> float:
    """Return the wall time of ``python -m module --help`` (or ``import rclpy`` for 'rclpy')."""
    cmd = ([sys.executable, '-c', 'import rclpy'] if module == 'rclpy'
           else [sys.executable, '-m', module, '--help'])
    start = time.perf_counter()
    subprocess.run(cmd, env=_env(), check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def import_profile(module: str) -> Tuple[float, List[str]]:
    """Return (cumulative import time of ``module`` in s, the HEAVY packages it loaded)."""
    done = subprocess.run([sys.executable, '-X', 'importtime', '-c', f'import {module}'],
                          env=_env(), check=True, capture_output=True, text=True)
    total, loaded = 0.0, []
    for line in done.stderr.splitlines():
        found = _LINE.match(line)
        if found is None:
            continue
        cumulative_us, name = int(found.group(1)), found.group(3)
        if name in HEAVY and name not in loaded:
            loaded.append(name)
        if name == module:
            total = cumulative_us * 1e-6
    return total, loaded


def main(argv=None) -> int:
    """Run the benchmark and print a markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--runs', type=int, default=5, help='runs of each (median)')
    args = parser.parse_args(argv)
    names = ['rclpy'] + list(EXECUTABLES)
    helps: Dict[str, List[float]] = {name: [] for name in names}
    imports: Dict[str, List[float]] = {name: [] for name in names}
    heavy: Dict[str, List[str]] = {}
    for _ in range(args.runs):
        for name in names:
            module = EXECUTABLES.get(name, 'rclpy')
            helps[name].append(help_s(module))
            seconds, heavy[name] = import_profile(module)
            imports[name].append(seconds)
    base_help, base_import = (statistics.median(helps['rclpy']),
                              statistics.median(imports['rclpy']))
    print(f'### Start-up imports: median of {args.runs} runs, ratios to import rclpy\n')
    print('| executable | `--help` (s) | ratio | import (s) | ratio | heavy packages loaded |')
    print('| --- | --- | --- | --- | --- | --- |')
    for name in names:
        label = '`import rclpy` (baseline)' if name == 'rclpy' else f'`{name}`'
        h, i = statistics.median(helps[name]), statistics.median(imports[name])
        loaded = ', '.join(heavy[name]) or 'none'
        print(f'| {label} | {h:.2f} | {h / base_help:.1f} | {i:.2f} | {i / base_import:.1f} | '
              f'{loaded} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
