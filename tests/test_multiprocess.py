"""Several JAX processes on this machine (`jaxmpc.multiprocess`, `jaxmpc.distributed`).

The slow tests start real processes through the launcher (`multiprocess.launch`, and
`python -m jaxmpc.multiprocess`):
2 processes x 2 CPU devices run a small Monte Carlo whose every episode equals the one-process,
one-device run; a process killed mid-run makes the launcher stop the other and name it.
The others check the layout read from the environment and the launcher on plain commands.
"""

import io
import json
import signal
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from jaxmpc import cli, multiprocess
from jaxmpc.multiprocess import Layout

# A small Monte Carlo through `episode_monte_carlo` with its default `devices=None`: the
# default device in one process, every process's devices (rows split) in several. The
# time-triggered MPC of a double integrator is the cheapest closed loop to compile that
# still has the QP's batched rule (its second pass sorts and gathers across the batch).
MONTE_CARLO = textwrap.dedent(
    """
    import json, sys
    import jax
    from jaxmpc import multiprocess
    layout = multiprocess.initialize(timeout_s=120, heartbeat_s=20)
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp, numpy as np, jaxmpc
    from jaxmpc import compile_cache, distributed
    from jaxmpc.experiments.montecarlo import episode_monte_carlo
    compile_cache.enable(min_compile_s=0.2)

    def model(x, u, p):
        return jnp.array([x[0] + 0.1 * x[1], x[1] + 0.1 * u[0]])

    problem = jaxmpc.setup(
        model, x_ref=jnp.zeros(2), x_lower=-jnp.ones(2), x_upper=jnp.ones(2),
        u_lower=-jnp.ones(1), u_upper=jnp.ones(1), Q=jnp.eye(2), R=jnp.eye(1), horizon=3,
        delta=0.1, eta_1=1e-3, mismatch=0.0, eta_H=0.0, curvature=jnp.zeros(3))
    plant = jaxmpc.Plant(init=lambda x0, p: x0, step=lambda x, u, w, p: model(x, u, p) + w,
                         measure=lambda x, p: x, params=(), nx=2, nu=1)
    controller = jaxmpc.time_triggered_mpc(problem.spec, 2)
    reduce = lambda t: {"xs": t.xs, "us": t.us, "ws": t.ws, "status": t.info.status,
                        "fallback": np.any(t.info.fallback, axis=1)}
    # 14 episodes in chunks of 8: the second is padded to 8 rows too (2 per device).
    out = episode_monte_carlo(controller, plant, jnp.array([0.5, 0.0]), problem.params, reduce,
                              samples=14, steps=8, eta_1=2e-3, seed=5, chunk=8)
    # Each device runs on its own rows: a sort along the batch sorts each device's rows.
    mesh = distributed.sample_mesh()
    sort = distributed.shard_batched(lambda x: jnp.sort(x, axis=0), mesh, (True,))
    rows = distributed.gather(sort(np.arange(8.0)[::-1, None]))[:, 0]
    if jax.process_index() == 0:
        result = {k: np.asarray(v).tolist() for k, v in out.items()}
        result.update(layout=layout._asdict(), devices=len(jax.devices()), sorted=rows.tolist())
        with open(sys.argv[1], "w") as f:
            json.dump(result, f)
    """
)

# Process 1 kills itself between two gathers; process 0 then waits in the second one.
KILLED = textwrap.dedent(
    """
    import os, signal, time
    import jax
    from jaxmpc import distributed, multiprocess
    multiprocess.initialize(timeout_s=60, heartbeat_s=60)
    mesh = distributed.sample_mesh()
    x = distributed.rows_array(mesh, (2, 1), lambda rows: rows[:, None] * 1.0)
    print("first gather", distributed.gather(x).ravel().tolist(), flush=True)
    if jax.process_index() == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    distributed.gather(x)
    time.sleep(600)
    """
)


LAYOUTS = {"2x2": (2, 2), "1x1": (1, 1)}


def _launcher(processes, devices, script, *args, timeout=300):
    return [
        sys.executable,
        "-m",
        "jaxmpc.multiprocess",
        "--processes",
        str(processes),
        "--devices-per-process",
        str(devices),
        "--timeout",
        str(timeout),
        "--",
        sys.executable,
        str(script),
        *map(str, args),
    ]


@pytest.mark.slow
def test_two_processes_equal_one_process_sample_by_sample(tmp_path):
    # The suite's XLA flags (conftest) and compile cache ($JAXMPC_COMPILE_CACHE) are inherited.
    script = tmp_path / "monte_carlo.py"
    script.write_text(MONTE_CARLO)

    def run(name, processes, devices):
        out = io.StringIO()
        command = [sys.executable, str(script), str(tmp_path / f"{name}.json")]
        code = multiprocess.launch(command, processes, devices, timeout_s=300, out=out, err=out)
        return code, out.getvalue()

    # Both layouts at once (three processes on this machine's cores), launched from here.
    with ThreadPoolExecutor(2) as pool:
        runs = {name: pool.submit(run, name, *layout) for name, layout in LAYOUTS.items()}
    for name, future in runs.items():
        code, output = future.result()
        assert code == 0, f"{name}:\n{output[-4000:]}"
    two, one = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("2x2", "1x1"))
    assert two["layout"]["processes"] == 2 and two["devices"] == 4
    assert one["layout"]["processes"] == 1 and one["devices"] == 1
    assert two["sorted"] == [6.0, 7.0, 4.0, 5.0, 2.0, 3.0, 0.0, 1.0]  # per device, no exchange
    assert one["sorted"] == sorted(one["sorted"])
    # The same disturbances, statuses and fallbacks, bit for bit, in the same episode order.
    for key in ("ws", "status", "fallback"):
        np.testing.assert_array_equal(np.asarray(two[key]), np.asarray(one[key]), err_msg=key)
    assert np.asarray(two["ws"]).shape == (14, 8, 2)
    # States and inputs agree to rounding (measured: at most 2e-16; the two layouts compile
    # separate programs).
    for key in ("xs", "us"):
        diff = np.max(np.abs(np.asarray(two[key]) - np.asarray(one[key])))
        assert diff <= 1e-12, (key, diff)
    # Each episode follows its own disturbance: x+ = A x + B u + w.
    xs, us, ws = (np.asarray(two[k]) for k in ("xs", "us", "ws"))
    step = np.stack([xs[:, :-1, 0] + 0.1 * xs[:, :-1, 1], xs[:, :-1, 1] + 0.1 * us[:, :, 0]], -1)
    np.testing.assert_allclose(xs[:, 1:], step + ws, atol=1e-12)


@pytest.mark.slow
def test_a_killed_process_stops_the_run_with_its_name(tmp_path):
    script = tmp_path / "killed.py"
    script.write_text(KILLED)
    start = time.monotonic()
    done = subprocess.run(
        _launcher(2, 1, script, timeout=120), capture_output=True, text=True, timeout=180
    )
    seconds = time.monotonic() - start
    assert "[p0] first gather [0.0, 1.0]" in done.stdout, done.stdout[-3000:]
    assert "[p1] first gather [0.0, 1.0]" in done.stdout
    assert "process 1 of 2 was killed by SIGKILL" in done.stderr, done.stderr[-3000:]
    assert done.returncode == 128 + signal.SIGKILL
    assert seconds < 60, seconds  # the launcher noticed at once: no heartbeat timeout, no hang


def test_layout_from_the_environment():
    assert multiprocess.layout_from_env({}) == Layout(1, 0, None, "single")
    jax_env = {"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "4", "JAX_PROCESS_ID": "3"}
    assert multiprocess.layout_from_env(jax_env) == Layout(4, 3, "h:1", "jax")
    slurm = dict.fromkeys(("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_LOCALID"), "0")
    slurm.update(SLURM_NTASKS="8", SLURM_PROCID="5")
    assert multiprocess.layout_from_env(slurm) == Layout(8, 5, None, "slurm")
    ompi = {"OMPI_MCA_orte_hnp_uri": "x", "OMPI_COMM_WORLD_SIZE": "2", "OMPI_COMM_WORLD_RANK": "1"}
    assert multiprocess.layout_from_env(ompi) == Layout(2, 1, None, "openmpi")
    # JAX's variables win over a cluster's; one process needs no call to JAX at all.
    assert multiprocess.layout_from_env({**slurm, **jax_env}).source == "jax"
    assert multiprocess.initialize({}) == Layout(1, 0, None, "single")


@pytest.mark.parametrize(
    "env, message",
    [
        ({"JAX_NUM_PROCESSES": "2"}, "JAX_COORDINATOR_ADDRESS, JAX_PROCESS_ID not"),
        ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "two", "JAX_PROCESS_ID": "0"},
         "JAX_NUM_PROCESSES: expected an integer"),
        ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "2"},
         r"JAX_PROCESS_ID: expected 0 .. 1"),
        ({"JAX_COORDINATOR_ADDRESS": "h", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "0"},
         "JAX_COORDINATOR_ADDRESS: expected host:port"),
    ],
)  # fmt: skip
def test_bad_layout_variables_are_named(env, message):
    with pytest.raises(ValueError, match=message):
        multiprocess.layout_from_env(env)


def test_process_env_sets_the_layout_and_the_device_count():
    base = {"XLA_FLAGS": "--a=1 --xla_force_host_platform_device_count=8", "KEEP": "1"}
    env = multiprocess.process_env(base, 1, 3, 4567, 2)
    assert env["JAX_COORDINATOR_ADDRESS"] == "127.0.0.1:4567"
    assert (env["JAX_NUM_PROCESSES"], env["JAX_PROCESS_ID"]) == ("3", "1")
    assert env["XLA_FLAGS"] == "--a=1 --xla_force_host_platform_device_count=2"
    assert env["JAX_PLATFORMS"] == "cpu" and env["KEEP"] == "1"
    assert multiprocess.process_env({"JAX_PLATFORMS": "cuda"}, 0, 1, 1, None)["JAX_PLATFORMS"] == (
        "cuda"
    )


def _launch_python(code, processes=2, timeout_s=None):
    out, err = io.StringIO(), io.StringIO()
    start = time.monotonic()
    code = multiprocess.launch(
        [sys.executable, "-c", code], processes, timeout_s=timeout_s, out=out, err=err
    )
    return code, out.getvalue(), err.getvalue(), time.monotonic() - start


def test_launcher_stops_the_others_when_one_fails():
    code, out, err, seconds = _launch_python(
        "import os, sys, time\n"
        "i = int(os.environ['JAX_PROCESS_ID'])\n"
        "print('hello', i, os.environ['JAX_NUM_PROCESSES'], flush=True)\n"
        "time.sleep(0.5 if i == 0 else 60)\n"
        "sys.exit(3)\n"
    )
    assert code == 3 and "process 0 of 2 exited with code 3" in err, err
    assert "[p0] hello 0 2" in out and "[p1] hello 1 2" in out
    assert seconds < 20  # process 1 was stopped, not waited for


def test_launcher_timeout_and_success():
    code, _, err, seconds = _launch_python("import time; time.sleep(60)", timeout_s=1.0)
    assert code == 124 and "timed out after 1 s with process(es) 0, 1 of 2" in err, err
    assert seconds < 20
    assert _launch_python("print('ok')", processes=3)[0] == 0
    with pytest.raises(ValueError, match="processes: expected an int >= 1"):
        multiprocess.launch(["true"], 0)
    with pytest.raises(ValueError, match="command: expected a non-empty list"):
        multiprocess.launch([], 2)


def test_launcher_command_line_needs_the_separator(capsys):
    assert multiprocess.main(["--processes", "2", "true"]) == 2
    assert "'--' before the command is required" in capsys.readouterr().err


def test_cli_processes_flag_relaunches_the_same_command(monkeypatch):
    calls = []
    monkeypatch.delenv("JAX_PROCESS_ID", raising=False)
    monkeypatch.setattr(multiprocess, "launch", lambda *a: calls.append(a) or 0)
    argv = ["montecarlo", "reaching", "--samples", "8", "--processes", "2"]
    argv += ["--devices-per-process", "2"]
    assert cli.main(argv) == 0
    (command, processes, devices), = calls  # fmt: skip
    assert (processes, devices) == (2, 2)
    assert command[0] == sys.executable and command[-len(argv) :] == argv
    assert cli.main(["validate", "--out", "x", "--processes", "0"]) == 2
