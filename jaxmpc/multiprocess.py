"""Several JAX processes: the process layout from the environment, and a launcher for one
machine.

One program runs in every process (JAX's multi-controller model). Before any other JAX call,
`initialize()` reads the layout from the environment and calls `jax.distributed.initialize`;
with one process it does nothing. The variables, in the order they are looked at:

* JAX's own: `JAX_COORDINATOR_ADDRESS` (`host:port` of process 0), `JAX_NUM_PROCESSES`,
  `JAX_PROCESS_ID` (all three, or none);
* a cluster's, which `jax.distributed.initialize` detects itself: SLURM (`SLURM_NTASKS`,
  `SLURM_PROCID`, `SLURM_JOB_ID`, `SLURM_STEP_NODELIST`, `SLURM_LOCALID`; `srun` sets them) or
  Open MPI (`OMPI_COMM_WORLD_SIZE`, `OMPI_COMM_WORLD_RANK`, `OMPI_MCA_orte_hnp_uri`; `mpirun`).

On CPU the cross-process collectives are gloo's (`jax_cpu_collectives_implementation`, set
before `initialize`). Every process compiles its programs itself: with JAX 0.10.2 on CPU,
`jax_share_binary_between_hosts` leaves process 1 waiting for a binary that process 0 files
under another key (`GetKeyValue() timed out with key: jit_...`).

`launch`, also `python -m jaxmpc.multiprocess --processes N [--devices-per-process K] -- CMD`
(or `python -m jaxmpc.distributed ...`, the same `main`), starts `N` copies of a command on
this machine with a free local port as coordinator, each with `K` CPU devices
(`XLA_FLAGS=--xla_force_host_platform_device_count=K`), forwards their output prefixed
`[pI]`, and stops the others as soon as one fails, naming it. Nothing here imports JAX at
module level, so the launcher starts no backend.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from typing import NamedTuple

JAX_VARIABLES = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
_SLURM = ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID", "SLURM_LOCALID")
_OMPI = ("OMPI_MCA_orte_hnp_uri", "OMPI_COMM_WORLD_SIZE", "OMPI_COMM_WORLD_RANK")
_DEVICE_FLAG = "--xla_force_host_platform_device_count"


class Layout(NamedTuple):
    """Where this process stands. `processes`: how many run; `process_id`: this one's index;
    `coordinator`: `host:port` of process 0 (`None`: JAX finds it from the cluster's
    variables); `source`: `"jax"`, `"slurm"`, `"openmpi"` or `"single"`."""

    processes: int
    process_id: int
    coordinator: str | None
    source: str


def _int_variable(environ: Mapping[str, str], name: str, lower: int) -> int:
    text = environ[name]
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{name}: expected an integer, got {text!r}") from None
    if value < lower:
        raise ValueError(f"{name}: expected an integer >= {lower}, got {value}")
    return value


def _jax_layout(environ: Mapping[str, str]) -> Layout:
    missing = [name for name in JAX_VARIABLES if not environ.get(name)]
    if missing:
        given = [name for name in JAX_VARIABLES if name not in missing]
        raise ValueError(
            f"{', '.join(given)} set but {', '.join(missing)} not: set all of "
            f"{', '.join(JAX_VARIABLES)} (or none, for one process)"
        )
    processes = _int_variable(environ, "JAX_NUM_PROCESSES", 1)
    process_id = _int_variable(environ, "JAX_PROCESS_ID", 0)
    if process_id >= processes:
        raise ValueError(
            f"JAX_PROCESS_ID: expected 0 .. {processes - 1} (JAX_NUM_PROCESSES = {processes}), "
            f"got {process_id}"
        )
    coordinator = environ["JAX_COORDINATOR_ADDRESS"]
    if ":" not in coordinator:
        raise ValueError(f"JAX_COORDINATOR_ADDRESS: expected host:port, got {coordinator!r}")
    return Layout(processes, process_id, coordinator, "jax")


def layout_from_env(environ: Mapping[str, str] | None = None) -> Layout:
    """The process layout the environment (default `os.environ`) describes: JAX's variables,
    else SLURM's, else Open MPI's, else one process. Raises `ValueError` naming the variable
    when JAX's are incomplete or not integers."""
    environ = os.environ if environ is None else environ
    if any(environ.get(name) for name in JAX_VARIABLES):
        return _jax_layout(environ)
    if all(name in environ for name in _SLURM):
        count = _int_variable(environ, "SLURM_NTASKS", 1)
        return Layout(count, _int_variable(environ, "SLURM_PROCID", 0), None, "slurm")
    if all(name in environ for name in _OMPI):
        count = _int_variable(environ, "OMPI_COMM_WORLD_SIZE", 1)
        return Layout(count, _int_variable(environ, "OMPI_COMM_WORLD_RANK", 0), None, "openmpi")
    return Layout(1, 0, None, "single")


def initialize(
    environ: Mapping[str, str] | None = None,
    timeout_s: int = 300,
    heartbeat_s: int = 60,
    shutdown_s: int = 30,
) -> Layout:
    """Join the processes the environment describes (`layout_from_env`); a no-op for one
    process or when JAX's distributed runtime is already up. Call it before any other JAX
    computation. `timeout_s`: how long to wait for every process to connect;
    `heartbeat_s`: after how long without a heartbeat a process counts as dead (the others
    then stop with an error instead of waiting); `shutdown_s`: how long a process that ends
    waits for the others at exit. Returns the layout."""
    layout = layout_from_env(environ)
    if layout.processes == 1:
        return layout
    import jax

    if jax.distributed.is_initialized():
        return layout
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=layout.coordinator,
        num_processes=layout.processes,
        process_id=layout.process_id,
        initialization_timeout=int(timeout_s),
        heartbeat_timeout_seconds=int(heartbeat_s),
        shutdown_timeout_seconds=int(shutdown_s),
    )
    return layout


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on `host` now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def process_env(
    base: Mapping[str, str], index: int, processes: int, port: int, devices: int | None
) -> dict:
    """The environment of process `index` of `processes` started by `launch`: JAX's three
    variables (coordinator `127.0.0.1:port`), unbuffered output, the CPU platform unless
    `base` names one, and `devices` CPU devices (replacing any device count in XLA_FLAGS)."""
    env = {**base, "PYTHONUNBUFFERED": "1"}
    env.update(
        JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
        JAX_NUM_PROCESSES=str(processes),
        JAX_PROCESS_ID=str(index),
    )
    env.setdefault("JAX_PLATFORMS", "cpu")
    if devices is not None:
        flags = [f for f in env.get("XLA_FLAGS", "").split() if not f.startswith(_DEVICE_FLAG)]
        env["XLA_FLAGS"] = " ".join([*flags, f"{_DEVICE_FLAG}={devices}"])
    return env


def _forward(stream, prefix: str, out, lock: threading.Lock) -> None:
    for line in iter(stream.readline, ""):
        with lock:
            out.write(f"{prefix}{line}")
            out.flush()
    stream.close()


def _describe(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


def _stop(procs: Sequence[subprocess.Popen], grace_s: float = 2.0) -> None:
    """Terminate the process groups still running (SIGTERM, then SIGKILL after `grace_s`)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        running = [p for p in procs if p.poll() is None]
        for p in running:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        while any(p.poll() is None for p in running) and time.monotonic() < deadline:
            time.sleep(0.05)


def _check_launch(command, processes, devices_per_process, timeout_s) -> None:
    if not command or not all(isinstance(c, str) for c in command):
        raise ValueError(f"command: expected a non-empty list of strings, got {command!r}")
    if not isinstance(processes, int) or processes < 1:
        raise ValueError(f"processes: expected an int >= 1, got {processes!r}")
    if devices_per_process is not None and (
        not isinstance(devices_per_process, int) or devices_per_process < 1
    ):
        raise ValueError(
            f"devices_per_process: expected an int >= 1 or None, got {devices_per_process!r}"
        )
    if timeout_s is not None and not timeout_s > 0:
        raise ValueError(f"timeout_s: expected a number of seconds > 0 or None, got {timeout_s!r}")


def _watch(procs, timeout_s) -> tuple[int, str | None]:
    """Wait for every process: `(0, None)` when all exit 0, else the first failure's (or the
    timeout's) exit code and the message that names it."""
    start = time.monotonic()
    n = len(procs)
    while True:
        codes = [p.poll() for p in procs]
        failed = [(i, c) for i, c in enumerate(codes) if c not in (None, 0)]
        if failed:
            i, code = failed[0]
            message = f"process {i} of {n} {_describe(code)}; the others still running were stopped"
            return (code if code > 0 else 128 - code), message
        if all(c == 0 for c in codes):
            return 0, None
        if timeout_s is not None and time.monotonic() - start > timeout_s:
            left = ", ".join(str(i) for i, c in enumerate(codes) if c is None)
            return 124, f"timed out after {timeout_s:g} s with process(es) {left} of {n} running"
        time.sleep(0.05)


def launch(
    command: Sequence[str],
    processes: int,
    devices_per_process: int | None = None,
    timeout_s: float | None = None,
    env: Mapping[str, str] | None = None,
    out=None,
    err=None,
) -> int:
    """Run `command` (a list, as for `subprocess`) as `processes` JAX processes on this
    machine (`process_env`: a local coordinator, `devices_per_process` CPU devices each)
    and return the exit code: 0 when every process exits 0; else the first failure's code
    (128 + N for signal N), after stopping the others and printing which process failed; 124
    past `timeout_s` (default: no limit). Output lines are forwarded to `out` (default
    stdout) prefixed `[pI] `; the launcher's own messages go to `err` (default stderr)."""
    _check_launch(command, processes, devices_per_process, timeout_s)
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    base = os.environ if env is None else env
    port = free_port()
    lock, procs, threads = threading.Lock(), [], []
    code, message = 1, None
    try:
        for i in range(processes):
            proc = subprocess.Popen(
                list(command),
                env=process_env(base, i, processes, port, devices_per_process),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                start_new_session=True,  # its own process group: `_stop` ends its children too
            )
            procs.append(proc)
            thread = threading.Thread(target=_forward, args=(proc.stdout, f"[p{i}] ", out, lock))
            thread.start()
            threads.append(thread)
        code, message = _watch(procs, timeout_s)
    except BaseException as error:  # KeyboardInterrupt, a command that cannot start
        message = f"the launcher stopped ({type(error).__name__}: {error}); processes stopped"
        raise
    finally:
        _stop(procs)
        for thread in threads:
            thread.join(timeout=5.0)
        if message is not None:
            print(f"jaxmpc launcher: {message}", file=err, flush=True)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m jaxmpc.multiprocess --processes N [--devices-per-process K] [--timeout S]
    -- CMD ARGS...`: `launch`, exiting with its code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" not in argv:
        print(
            "usage: python -m jaxmpc.multiprocess --processes N [--devices-per-process K] "
            "[--timeout S] -- CMD ARGS...  (the '--' before the command is required)",
            file=sys.stderr,
        )
        return 2
    split = argv.index("--")
    parser = argparse.ArgumentParser(
        prog="python -m jaxmpc.multiprocess",
        description="Run a command as several JAX processes on this machine.",
    )
    parser.add_argument("--processes", type=int, required=True, help="how many processes")
    parser.add_argument(
        "--devices-per-process", type=int, default=None, help="CPU devices of each process"
    )
    parser.add_argument(
        "--timeout", type=float, default=None, help="stop everything after this many seconds"
    )
    args = parser.parse_args(argv[:split])
    try:
        return launch(argv[split + 1 :], args.processes, args.devices_per_process, args.timeout)
    except ValueError as error:
        parser.error(str(error))


if __name__ == "__main__":
    sys.exit(main())
