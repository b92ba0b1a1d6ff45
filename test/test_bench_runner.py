"""
``make bench`` runs every benchmark (issue 14): bench/run_all.py, with a stub runner.

The stub stands in for the child processes, so no slow benchmark runs here; the reference list
is an independent glob of the folder.
"""

from pathlib import Path
import runpy
import subprocess
import sys

ROOT = Path(__file__).resolve().parent.parent
RUN_ALL = runpy.run_path(str(ROOT / 'bench' / 'run_all.py'))


def bench_files() -> list:
    """Return every bench/bench_*.py, found independently of run_all."""
    return sorted(str(path) for path in (ROOT / 'bench').iterdir()
                  if path.name.startswith('bench_') and path.suffix == '.py')


def test_every_benchmark_runs_even_after_one_fails():
    """Each bench_*.py gets its own command; a failing first one does not stop the others."""
    calls = []

    def stub(command: list) -> int:
        calls.append(command)
        return 3 if len(calls) == 1 else 0

    code = RUN_ALL['main']([], runner=stub)
    assert sorted(command[1] for command in calls) == bench_files()
    assert len(bench_files()) >= 4
    assert all(command[0] == sys.executable for command in calls)
    assert code == 1, 'a failed benchmark must fail make bench'


def test_all_succeeding_gives_zero_and_names_select():
    """Zero when every benchmark succeeds; names run only those; an unknown name is exit 2."""
    calls = []
    assert RUN_ALL['main']([], runner=lambda command: calls.append(command) or 0) == 0
    assert len(calls) == len(bench_files())
    calls.clear()
    assert RUN_ALL['main'](['bench_design'], runner=lambda c: calls.append(c) or 0) == 0
    assert [Path(c[1]).name for c in calls] == ['bench_design.py']
    assert RUN_ALL['main'](['bench_nothing'], runner=lambda c: 0) == 2


def test_list_prints_every_benchmark_without_running():
    """``run_all.py --list`` prints one command per benchmark file and runs none."""
    done = subprocess.run([sys.executable, str(ROOT / 'bench' / 'run_all.py'), '--list'],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    listed = sorted(line.split()[1] for line in done.stdout.splitlines())
    assert listed == bench_files()
    assert '##' not in done.stdout
