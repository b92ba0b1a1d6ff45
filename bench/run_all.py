"""
Run every benchmark of the package in turn and print their markdown tables.

Usage: ``python bench/run_all.py [--list] [NAME ...]`` (``make bench``). Every
``bench/bench_*.py`` runs, each in a child process of its own (a benchmark's
``sys.exit(main())`` then ends only that benchmark, and one that fails does not stop the rest);
``--list`` prints the command lines without running them. Each benchmark reports ratios against
a baseline measured in the same process, since this 2-core machine is shared and noisy.
"""

import argparse
from pathlib import Path
import subprocess
import sys
from typing import Callable, List, Optional, Sequence, Tuple

HERE = Path(__file__).resolve().parent
#: Extra arguments under ``make bench``: the soak runs its one-minute form (10 min by hand).
ARGUMENTS = {'bench_soak': ['--quick']}

Runner = Callable[[List[str]], int]


def benchmarks() -> List[str]:
    """Return the names of every ``bench/bench_*.py``, sorted."""
    return sorted(path.stem for path in HERE.glob('bench_*.py'))


def plan(names: Sequence[str]) -> List[Tuple[str, List[str]]]:
    """
    Return (name, command line) of each benchmark to run.

    Raises
    ------
    ValueError
        For a name that is no benchmark of this folder.

    """
    known = benchmarks()
    unknown = [name for name in names if name not in known]
    if unknown:
        raise ValueError(f"no benchmark {', '.join(unknown)} (known: {', '.join(known)})")
    return [(name, [sys.executable, str(HERE / f'{name}.py'), *ARGUMENTS.get(name, [])])
            for name in (names or known)]


def _run(command: List[str]) -> int:
    return subprocess.run(command, cwd=HERE.parent, check=False).returncode


def main(argv: Optional[Sequence[str]] = None, runner: Runner = _run) -> int:
    """
    Run the named benchmarks (all by default) and return 0 only if every one succeeded.

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments (``sys.argv[1:]`` by default).
    runner : callable
        Runs one command line and returns its exit code (a test injects its own).

    """
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--list', action='store_true', help='print the commands, run nothing')
    parser.add_argument('names', nargs='*', help='benchmarks to run (default: all)')
    options = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        commands = plan(options.names)
    except ValueError as err:
        print(f'bench: {err}', file=sys.stderr)
        return 2
    codes = {}
    for name, command in commands:
        if options.list:
            print(' '.join(command))
            continue
        print(f'\n## {name}\n', flush=True)
        codes[name] = runner(command)
    failed = [name for name, code in codes.items() if code != 0]
    if codes:
        print(f'\nbench: {len(codes) - len(failed)} of {len(codes)} benchmarks succeeded'
              + (f" (failed: {', '.join(failed)})" if failed else ''), flush=True)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
