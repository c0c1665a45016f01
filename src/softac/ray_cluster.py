"""Ray: reaching it (``--ray [ADDRESS]``), and ``softac compare --ray [ADDRESS]``'s runs as Ray tasks.

``softac sweep --ray`` runs its trials as Ray Tune trials in :func:`softac.sweep.sweep_on_ray`, the sweep's own
code, which reaches Ray through this module. A sweep on Ray is the same sweep: Optuna's sampler proposes each
trial through Ray Tune's ``OptunaSearch``, whose study lives in the sweep's own storage (so the trials land in the
same table, beside any run here without Ray), and ASHA stops the trials that fall behind (FIFO with ``pruner:
none``). Each trial runs the same :func:`softac.sweep.run_trial` steps, :func:`softac.train.loop.train` per seed,
on as many torch threads as Ray gives it CPUs, and checkpoints before each report, so a trial ASHA stops keeps
its checkpoint. On a cluster the run directories are written on the node that ran the trial, at the sweep
directory's absolute path (a shared file system puts them together); the nodes need softac installed.

A Ray address that does not answer is a one-line error within seconds: the address is tried with a plain TCP
connection first, since ``ray.init`` would wait for it much longer.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from softac import config as C

INSTALL = "--ray needs Ray Tune: pip install 'softac[ray]'"
ANSWER_S = 3.0  # how long an address may take to accept a connection
DEFAULT_PORT = {"ray": 10001, "": 6379}  # Ray Client's port, the GCS's


def require_ray():
    """Ray and Ray Tune, imported; a one-line error naming the extra to install where they are missing."""
    try:
        import ray
        from ray import tune  # noqa: F401  (Tune is the part the sweep needs)
    except ImportError:
        raise C.ConfigError(INSTALL) from None
    return ray


def _host_port(address: str) -> tuple[str, int]:
    """``host:port``, ``ray://host:port`` or ``[::1]:port`` as (host, port); the port defaults to Ray's."""
    scheme, _, rest = address.rpartition("://")
    bad = C.ConfigError(f"--ray {address}: expected host:port, ray://host:port or auto")
    if scheme not in DEFAULT_PORT or not rest:
        raise bad
    if rest.startswith("["):
        host, _, port = rest[1:].partition("]")
        port = port.removeprefix(":")
    else:
        host, _, port = rest.partition(":")
    port = port or str(DEFAULT_PORT[scheme])
    if not host or not port.isdigit():
        raise bad
    return host, int(port)


def check_answers(address: str, timeout: float = ANSWER_S) -> None:
    """A one-line error unless a gRPC server (Ray's GCS, or its client server for ray://) answers at ``address``
    within ``timeout`` seconds: a port nobody listens on, or something that accepts and never speaks, would make
    ``ray.init`` wait for minutes."""
    host, port = _host_port(address)
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
            sock.settimeout(timeout)
            # HTTP/2's client preface and an empty SETTINGS frame; a gRPC server answers with its SETTINGS frame.
            sock.sendall(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0]))
            head = sock.recv(9)
    except OSError as e:
        why = f"no answer within {timeout:.0f} s" if isinstance(e, TimeoutError) else (e.strerror or str(e))
        raise C.ConfigError(f"Ray address {address} does not answer ({why}); start a cluster there with "
                            f"`ray start --head`, or give --ray alone for a local Ray") from None
    if len(head) < 9 or head[3] != 4:
        raise C.ConfigError(f"Ray address {address} answers, but not as Ray does (no gRPC server there); give the "
                            f"head node's address (`ray start --head` prints it)")


def connect(address: str | None) -> bool:
    """Connect to the Ray cluster at ``address`` (``"local"``/None: start one here, with every core); returns
    whether this call started Ray (then the caller shuts it down)."""
    ray = require_ray()
    if ray.is_initialized():
        return False  # the caller's own Ray (a test, a notebook) is used as it is
    local = address in (None, "local")
    if not local and address != "auto":
        check_answers(address)
    try:
        ray.init(address=None if local else address, include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:200]
        raise C.ConfigError(f"Ray at {address or 'local'} could not be joined: {first}") from None
    return True


def slots() -> int:
    """The cluster's CPUs: how many one-thread runs it takes at a time."""
    return max(1, int(require_ray().cluster_resources().get("CPU", 1)))


# --------------------------------------------------------------------------- softac compare --ray
class _RayProcess:
    """A Ray task seen as a ``subprocess.Popen``: ``poll``, ``returncode``, ``terminate``, ``wait``."""

    def __init__(self, ref):
        self.ref, self.returncode = ref, None

    def poll(self):
        if self.returncode is None:
            ray = require_ray()
            ready, _ = ray.wait([self.ref], timeout=0)
            if ready:
                try:
                    self.returncode = ray.get(self.ref)
                except Exception:  # the task died (its node, Ray itself): a failed run, as a crashed process is
                    self.returncode = 1
        return self.returncode

    def terminate(self):
        require_ray().cancel(self.ref)  # the task's KeyboardInterrupt stops its `softac train`, which checkpoints

    def wait(self):
        while self.poll() is None:
            time.sleep(0.2)
        return self.returncode


def _train_task(args: list[str], config_path: str, config_text: str, log_path: str) -> int:
    """On a Ray worker: the run's ``softac train`` process, from the config the driver wrote."""
    Path(config_path).parent.mkdir(parents=True, exist_ok=True)
    Path(config_path).write_text(config_text)
    run_dir = Path(args[args.index("--run-dir") + 1])
    # Resume or start afresh as the node sees the run directory (it may be another machine's disk).
    mode = "--resume" if (run_dir / "checkpoint.pt").exists() else "--force"
    cmd = [sys.executable, *[a for a in args if a not in ("--resume", "--force")], mode]
    with open(log_path, "a") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})
        try:
            return proc.wait()
        except BaseException:
            proc.terminate()
            proc.wait()
            raise


class RayLauncher:
    """``softac compare --ray``: each run a Ray task holding ``run.threads`` CPUs (one by default)."""

    def __init__(self, address: str | None):
        self.started = connect(address)
        self.slots = slots()
        self._task = require_ray().remote(_train_task)

    def __call__(self, job, cmd: list[str], out, env) -> _RayProcess:
        # Absolute paths: a Ray worker runs in a directory of its own, maybe on another machine.
        config_path = Path(cmd[cmd.index("train") + 1]).resolve()
        args = ["-m", "softac.cli", "train", str(config_path), "--run-dir", str(job.run_dir.resolve())]
        threads = job.cfg.run.threads
        ref = self._task.options(num_cpus=threads if threads != "auto" and threads else 1).remote(
            args, str(config_path), config_path.read_text(), str(Path(out.name).resolve()))
        return _RayProcess(ref)

    def close(self) -> None:
        if self.started:
            require_ray().shutdown()
