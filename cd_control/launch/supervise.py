"""
Child processes of a launcher, without ROS: start, forward output, notice death, stop, reap.

Each :class:`Child` runs in its own process group (so a Ctrl-C on the terminal reaches only the
launcher, which forwards it once), its stdout and stderr are forwarded line by line with a
``[name]`` prefix, and the last stderr line is kept to say why it died. :func:`stop_children`
sends SIGINT, then SIGTERM, then SIGKILL, each after a timeout, and reaps every child.
:class:`StopSignals` turns SIGINT and SIGTERM into an Event for the launcher's own loop.
"""

import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import threading
import time
from typing import Any, Dict, List, Optional, Sequence, TextIO

__all__ = ['Child', 'SIGINT_TIMEOUT_S', 'SIGTERM_TIMEOUT_S', 'StopSignals', 'exit_reason',
           'program_command', 'stop_children']

SIGINT_TIMEOUT_S = 10.0
SIGTERM_TIMEOUT_S = 5.0


class StopSignals:
    """While entered (in the main thread), SIGINT and SIGTERM set :attr:`event` instead."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signum: Optional[int] = None
        self._previous: Dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        self.signum = signum
        self.event.set()

    def __enter__(self) -> 'StopSignals':
        """Install the handlers."""
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        """Restore the previous handlers."""
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def program_command(program: str, module: str) -> List[str]:
    """
    Return the command of a package executable.

    The script next to this process's own in ``lib/cd_control`` (the same install), else the
    one on PATH, else the module's ``main`` through ``python -c``, as the console_scripts
    wrapper runs it (not every node module runs under ``python -m``).
    """
    sibling = Path(sys.argv[0]).resolve().parent / program
    if sibling.parent.name == 'cd_control' and os.access(sibling, os.X_OK) and sibling.is_file():
        return [str(sibling)]
    found = shutil.which(program)
    if found:
        return [found]
    return [sys.executable, '-c', f'import sys; from {module} import main; sys.exit(main())']


def exit_reason(code: int) -> str:
    """Return how a process ended, from its return code (negative: the signal)."""
    if code < 0:
        try:
            return f'killed by {signal.Signals(-code).name}'
        except ValueError:
            return f'killed by signal {-code}'
    return f'exit code {code}'


class Child:
    """One node executable as a child process (own process group), output forwarded."""

    def __init__(self, name: str, command: List[str]) -> None:
        self.name = name
        self.command = command
        self.last_stderr = ''
        self.proc = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, errors='replace',
                                     process_group=0)
        self._threads = [threading.Thread(target=self._forward, args=(pipe, out, keep),
                                          daemon=True)
                         for pipe, out, keep in ((self.proc.stdout, sys.stdout, False),
                                                 (self.proc.stderr, sys.stderr, True))]
        for thread in self._threads:
            thread.start()

    def _forward(self, pipe: TextIO, out: TextIO, keep: bool) -> None:
        for line in pipe:
            if keep and line.strip():
                self.last_stderr = line.strip()
            try:
                out.write(f'[{self.name}] {line}')
                out.flush()
            except (OSError, ValueError):
                pass

    def poll(self) -> Optional[int]:
        """Return the exit code, or None while it runs."""
        return self.proc.poll()

    def join_output(self, timeout: float = 2.0) -> None:
        """Wait for the forwarded output to end (the child has exited)."""
        for thread in self._threads:
            thread.join(timeout)

    def describe(self) -> str:
        """Return a one-line account of how it ended."""
        self.join_output()
        last = f'last stderr line: {self.last_stderr!r}' if self.last_stderr else 'no stderr'
        return (f'{self.name} (pid {self.proc.pid}) died: {exit_reason(self.proc.returncode)}; '
                f'{last}')


def stop_children(children: Sequence[Child]) -> None:
    """Stop the children: SIGINT, then SIGTERM, then SIGKILL, each after a timeout; reap all."""
    for signum, timeout in ((signal.SIGINT, SIGINT_TIMEOUT_S),
                            (signal.SIGTERM, SIGTERM_TIMEOUT_S), (signal.SIGKILL, None)):
        alive = [c for c in children if c.poll() is None]
        for child in alive:
            try:
                child.proc.send_signal(signum)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + (timeout if timeout is not None else 1e9)
        for child in alive:
            try:
                child.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    for child in children:
        child.join_output()
