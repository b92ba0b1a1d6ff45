"""
Install into a fresh venv from docs/deployment.md's own lines, and run the demo through limits.

Run as ``python3 bench/clean_install_check.py [--venv DIR]`` from anywhere (not part of
``make bench``: it installs wheels, minutes of work). The lines between the ``clean-install``
markers of docs/deployment.md run in bash (``set -e``) in the repository folder with
``VENV`` (default /tmp/cleanvenv, removed first) and a scratch ``BUILD`` folder, in an
environment stripped of the caller's Python and ROS variables; the demo's output goes into the
scratch folder. Printed: the demo's report, then the saturation of the controller's status
(``metrics.json``: how many samples had a zone at a limit) and the exit code.
"""

import argparse
import json
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import tempfile

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / 'docs' / 'deployment.md'
BLOCK = re.compile(r'<!-- clean-install[^>]*-->\s*```\n(.*?)```\s*<!-- /clean-install -->',
                   re.DOTALL)
#: Kept from the caller's environment: what a shell on a fresh machine has, plus pip's index.
KEPT = ('HOME', 'LANG', 'TERM', 'USER', 'TMPDIR')


def page_lines() -> str:
    """Return the shell lines of the deployment page's clean-install block."""
    found = BLOCK.search(PAGE.read_text())
    if found is None:
        raise SystemExit(f'no clean-install block in {PAGE}')
    return found.group(1)


def main(argv=None) -> int:
    """Run the block in a fresh venv; print the report and the saturation; return its code."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--venv', default='/tmp/cleanvenv', help='the venv to create')
    args = parser.parse_args(argv)
    shutil.rmtree(args.venv, ignore_errors=True)
    lines = page_lines()
    with tempfile.TemporaryDirectory() as build:
        env = {k: v for k, v in os.environ.items() if k in KEPT or k.startswith('PIP_')}
        env.update({'PATH': '/usr/local/bin:/usr/bin:/bin', 'VENV': args.venv, 'BUILD': build,
                    'ROS_DOMAIN_ID': os.environ.get('ROS_DOMAIN_ID', '76'),
                    'ROS_LOG_DIR': str(Path(build) / 'ros_log')})
        out = Path(build) / 'demo'
        script = 'set -e\n' + lines.replace('--processes', f'--processes --out {out}')
        done = subprocess.run(['bash', '-c', script], cwd=ROOT, env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        lines = done.stdout.splitlines()
        first = next((k for k, line in enumerate(lines) if line.startswith('demo:')),
                     max(0, len(lines) - 40))  # the install's output, up to the demo's start
        print('\n'.join(line for line in lines[first:] if '[recorder]' not in line))
        metrics = out / 'report' / 'metrics.json'
        if metrics.is_file():
            saturation = json.loads(metrics.read_text()).get('saturation')
            print(f'controller saturation (metrics.json): {saturation}')
        print(f'exit code {done.returncode}')
    return done.returncode


if __name__ == '__main__':
    sys.exit(main())
