"""
Small pieces shared by the package's command-line programs.

:class:`OneLineParser` turns a bad argument into one line on stderr and exit code 2 (the
interface promises a one-line reason); :func:`write_json` writes a report as strict JSON
(NaN and Inf, which JSON lacks, become null); :func:`parse_program_args` parses a program's own
arguments from a command line that may carry ``--ros-args`` (:func:`split_argv` keeps those).
"""

import argparse
import json
import math
from pathlib import Path
import sys
from typing import Any, List, NoReturn, Optional, Sequence, Tuple, Union

from rclpy.utilities import remove_ros_args

__all__ = ['OneLineParser', 'json_safe', 'parse_program_args', 'split_argv', 'write_json']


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


def split_argv(argv: Sequence[str]) -> Tuple[List[str], List[str]]:
    """
    Return (own arguments, the ROS arguments of every ``--ros-args`` block, without markers).

    Raises
    ------
    ValueError
        When rcl cannot parse the ROS arguments.

    """
    try:
        own = remove_ros_args(['program', *argv])[1:]
    except Exception as err:  # noqa: B902 - rcl reports bad --ros-args as RCLError types
        raise ValueError(f'bad ROS arguments: {err}'.replace('\n', ' ')) from err
    ros, inside = [], False
    for token in argv:
        if token == '--ros-args':
            inside = True
        elif inside and token == '--':
            inside = False
        elif inside:
            ros.append(token)
    return own, ros


def parse_program_args(parser: argparse.ArgumentParser,
                       argv: Optional[List[str]] = None) -> Union[argparse.Namespace, int]:
    """
    Parse a program's own arguments; the ``--ros-args ...`` go to ``ros_args`` (a list).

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
    try:
        own, ros_args = split_argv(list(sys.argv[1:] if argv is None else argv))
        args = parser.parse_args(own)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    except ValueError as err:
        print(f'{parser.prog}: {err}', file=sys.stderr)
        return 2
    args.ros_args = ros_args
    return args
