"""An environment in a child process that steps blocks on request: the pairing behind ``perf``'s
peer ratio and ``perf-compare``.

The child runs a script that builds an env named ``env`` and a zero action named ``zero``, prints
one JSON line (``hello``), then :data:`BLOCK_LOOP`: for each integer ``n`` read from stdin it times
``n`` calls of ``env.step`` (resets, which settle the grasp, are not timed) and prints
``{"steps_per_s": ...}``; 0 ends it. Blocks of two servers, or of a server and this process,
alternate so that the host's load drift hits both sides of each pair alike.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
from typing import Any

__all__ = ["BLOCK_LOOP", "BlockServer"]

BLOCK_LOOP = r"""
for line in sys.stdin:
    steps = int(line)
    if steps <= 0:
        break
    spent = 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(zero)
        spent += time.perf_counter() - t0
        if term or trunc:
            env.reset()
    print(json.dumps({"steps_per_s": steps / spent}), flush=True)
"""


class BlockServer:
    """Start ``argv`` (a Python running a script that ends in :data:`BLOCK_LOOP`) and read its hello.

    Args:
        argv: the command line; env, cwd: as ``subprocess.Popen``'s.
        what: names the server in the error raised when it exits before its hello.
    Raises:
        RuntimeError: the child exited first (its last stderr line is quoted).
    """

    def __init__(self, argv: list[str], what: str, env: dict[str, str] | None = None,
                 cwd: str | None = None) -> None:
        self._stderr = tempfile.TemporaryFile(mode="w+")   # a file, not a pipe: warnings cannot block the child
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr,
                                     text=True, env=env, cwd=cwd)
        line = self.proc.stdout.readline()
        if not line:
            self.proc.wait(timeout=60)
            self._stderr.seek(0)
            err = (self._stderr.read().strip().splitlines() or ["unknown error"])[-1]
            self._stderr.close()
            raise RuntimeError(f"{what}: {err}")
        self.hello: dict[str, Any] = json.loads(line)

    def block(self, steps: int) -> float:
        """env.step/s of one block of ``steps`` steps."""
        self.proc.stdin.write(f"{steps}\n")
        self.proc.stdin.flush()
        return float(json.loads(self.proc.stdout.readline())["steps_per_s"])

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.write("0\n")
            self.proc.stdin.flush()
            self.proc.wait(timeout=60)
        self._stderr.close()
