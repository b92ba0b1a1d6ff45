"""
Small pieces shared by the package's command-line programs.

:class:`OneLineParser` turns a bad argument into one line on stderr and exit code 2 (the
interface promises a one-line reason); :func:`write_json` writes a report as strict JSON
(NaN and Inf, which JSON lacks, become null); :func:`parse_program_args` parses a program's own
arguments from a command line that may carry ``--ros-args``.
"""

import argparse
import json
import math
from pathlib import Path
import sys
from typing import Any, List, NoReturn, Optional, Union

from rclpy.utilities import remove_ros_args

__all__ = ['OneLineParser', 'json_safe', 'parse_program_args', 'write_json']


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and exit 2."""

    def error(self, message: str) -> NoReturn:
        """Print ``prog: error: message`` and exit 2."""
        self.exit(2, f'{self.prog}: error: {message}\n')


def json_safe(value: Any) -> Any:
    """Return ``value`` with NaN and Inf replaced by None, recursively (lists, dicts)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_json(path: Path, value: Any) -> None:
    """Write ``value`` to ``path`` as indented strict JSON."""
    Path(path).write_text(json.dumps(json_safe(value), indent=2) + '\n', encoding='utf8')


def parse_program_args(parser: argparse.ArgumentParser,
                       argv: Optional[List[str]] = None) -> Union[argparse.Namespace, int]:
    """
    Parse a program's own arguments, ignoring ``--ros-args ...``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The program's parser; its ``prog`` names the program in messages.
    argv : list of str, optional
        The arguments without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    argparse.Namespace or int
        The parsed arguments, or the exit code when parsing ended the program: 0 for
        ``--help``, 2 for a bad argument or bad ROS arguments (with one line on stderr).

    """
    full = [parser.prog, *(sys.argv[1:] if argv is None else argv)]
    try:
        return parser.parse_args(remove_ros_args(full)[1:])
    except SystemExit as exit_:
        return int(exit_.code or 0)
    except Exception as err:  # noqa: B902 - rcl reports bad --ros-args as RCLError types
        print(f'{parser.prog}: bad ROS arguments: {err}'.replace('\n', ' '), file=sys.stderr)
        return 2
