"""
Run every benchmark of the package in turn and print their markdown tables.

Usage: ``python bench/run_all.py [NAME ...]`` (``make bench``). Each benchmark reports ratios
against a baseline measured in the same process, since this 2-core machine is shared and noisy.
"""

from pathlib import Path
import runpy
import sys

HERE = Path(__file__).resolve().parent
BENCHMARKS = ['bench_design', 'bench_controller', 'bench_startup', 'bench_mimo', 'bench_identify',
              'bench_mpc']


def main(argv: list) -> int:
    """Run the named benchmarks (all by default)."""
    sys.path.insert(0, str(HERE.parent))
    for name in argv or BENCHMARKS:
        path = HERE / f'{name}.py'
        if not path.is_file():
            print(f'bench: no benchmark {name} ({path})', file=sys.stderr)
            return 2
        print(f'\n## {name}\n', flush=True)
        runpy.run_path(str(path), run_name='__main__')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
