"""A child process whose output is echoed as it comes and which is stopped at a time limit.

`eval.bench_all` runs each part of the card so (its stderr echoed, its process group
stopped), and the card's gpu_tests part runs pytest so (its stdout echoed, the process
alone stopped).
"""

from __future__ import annotations

import collections
import dataclasses
import os
import signal
import subprocess
import threading
from typing import Callable, Sequence, TextIO


@dataclasses.dataclass(frozen=True)
class Finished:
    """How a watched child ended."""

    returncode: int  # its exit status (negative: killed by that signal)
    timed_out: bool  # it ran past its limit and was stopped
    lines: tuple[str, ...]  # the output lines read, without newlines (the last keep_lines)


def stop(proc: subprocess.Popen, grace_s: float, group: bool) -> None:
    """Stops the child: SIGTERM, then SIGKILL to whatever is left `grace_s` seconds later
    (or once it ended); `group`: to its whole process group (the child and what it started)."""

    def send(sig):
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)

    try:
        send(signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        pass
    try:
        send(signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def run_echoed(cmd: Sequence[str], limit_s: float | None, *, stream: str, echo: TextIO,
               group: bool, grace_s: float, join_s: float, keep_lines: int | None = None,
               interrupted: Callable[[], None] | None = None, **popen_kwargs) -> Finished:
    """Runs `cmd` until it ends or for `limit_s` seconds (None: no limit), writing each line
    of its `stream` to `echo` as it comes.

    Args:
      stream: "stderr" (its stdout is left alone) or "stdout" (its stderr merged into it).
      group: the child gets a session of its own and a stop reaches its process group.
      grace_s: seconds between a stop's SIGTERM and its SIGKILL (`stop`).
      join_s: seconds to wait for the last output after the child ended.
      keep_lines: how many of the last lines to keep (None: all).
      interrupted: when waiting is interrupted (Ctrl-C, a signal's exception), the child is
        stopped, this is called and the interrupt goes on; None: the interrupt goes on at
        once, the child left as it is.
      popen_kwargs: more arguments of subprocess.Popen (cwd, env).
    """
    pipes = ({"stderr": subprocess.PIPE} if stream == "stderr"
             else {"stdout": subprocess.PIPE, "stderr": subprocess.STDOUT})
    proc = subprocess.Popen(cmd, text=True, errors="replace", start_new_session=group,
                            **pipes, **popen_kwargs)
    lines: collections.deque = collections.deque(maxlen=keep_lines)
    source = proc.stderr if stream == "stderr" else proc.stdout

    def pump():  # echo the child's lines and keep them
        for line in source:
            lines.append(line.rstrip("\n"))
            echo.write(line)
            echo.flush()

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    timed_out = False
    try:
        proc.wait(limit_s)
    except subprocess.TimeoutExpired:
        timed_out = True
        stop(proc, grace_s, group)
    except BaseException:
        if interrupted is not None:
            stop(proc, grace_s, group)
            interrupted()
        raise
    reader.join(join_s)
    return Finished(proc.returncode, timed_out, tuple(lines))
