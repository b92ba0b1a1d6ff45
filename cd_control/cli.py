"""
Small pieces shared by the package's command-line programs.

:class:`OneLineParser` turns a bad argument into one line on stderr and exit code 2 (the
interface promises a one-line reason); :func:`write_json` writes a report as strict JSON
(NaN and Inf, which JSON lacks, become null).
"""

import argparse
import json
import math
from pathlib import Path
from typing import Any, NoReturn

__all__ = ['OneLineParser', 'json_safe', 'write_json']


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
