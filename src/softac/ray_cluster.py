"""Ray: ``softac sweep --ray [ADDRESS]`` as Ray Tune trials, and ``softac compare --ray [ADDRESS]``'s runs as Ray tasks.

A sweep on Ray is the same sweep: Optuna's sampler proposes each trial through Ray Tune's ``OptunaSearch``, whose
study lives in the sweep's own storage (so the trials land in the same table, beside any run here without Ray), and
ASHA stops the trials that fall behind (FIFO with ``pruner: none``). Each trial runs the same
:func:`softac.sweep.run_trial` steps, :func:`softac.train.loop.train` per seed, on as many torch threads as Ray
gives it CPUs, and checkpoints before each report, so a trial ASHA stops keeps its checkpoint. On a cluster the
run directories are written on the node that ran the trial, at the sweep directory's absolute path (a shared file
system puts them together); the nodes need softac installed.

A Ray address that does not answer is a one-line error within seconds: the address is tried with a plain TCP
connection first, since ``ray.init`` would wait for it much longer.
"""

from __future__ import annotations

import dataclasses
import json
import math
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


# --------------------------------------------------------------------------- softac sweep --ray
def _trial(config: dict, sweep) -> None:
    """A Ray Tune trial: :func:`softac.sweep.run_trial`'s steps, reporting each evaluation to Tune."""
    import ray
    import torch
    from ray import tune

    from softac.callbacks import Callback
    from softac.sweep import objective_of, run_finished, run_stats, trial_config, trial_dir
    from softac.train.loop import train

    threads = max(1, int(ray.get_runtime_context().get_assigned_resources().get("CPU", 1)))
    torch.set_num_threads(threads)
    settings, root = config["settings"], config["root"]
    dirs = [trial_dir(sweep, root) / f"seed{s}" for s in sweep.seeds]
    total = sweep.base_cfg.run.total_steps

    class Report(Callback):
        """Each evaluation to Tune, after a checkpoint of its step: ASHA may end this process at the report. Where
        the loop checkpoints at that step anyway, the report waits for its checkpoint instead of writing another."""

        def __init__(self, index: int):
            from softac.sweep import evals

            self.index, self.pending = index, None
            self.values = [r[sweep.objective.metric] for r in evals(dirs[index])]

        def on_eval(self, trainer, results):
            self.values.append(float(results.get(sweep.objective.metric, math.nan)))
            recent = self.values[-sweep.objective.last_k:]
            self.pending = {"running": float(sum(recent) / len(recent)), "env_steps": self.index * total + trainer.step}
            every, step = trainer.cfg.run.checkpoint_every, trainer.step
            if not (step // every > (step - trainer.collector.n) // every or step >= total):
                trainer.checkpoint()
                self.send()

        def on_checkpoint(self, trainer, path):
            if self.pending is not None:
                self.send()

        def send(self):
            metrics, self.pending = {**self.pending, **run_stats(dirs)}, None
            if self.index == len(dirs) - 1 and metrics["env_steps"] >= len(dirs) * total:
                value, per_seed = objective_of(sweep, dirs)
                metrics.update(objective=value, per_seed=json.dumps(dict(zip(map(str, sweep.seeds), per_seed))))
            tune.report(metrics)

    trained_last = False
    for i, (seed, run_dir) in enumerate(zip(sweep.seeds, dirs)):
        cfg = trial_config(sweep, settings, seed, threads)
        if run_finished(run_dir, cfg):
            continue  # a trial run again after an interrupt: its finished seeds stand
        resume = (run_dir / "checkpoint.pt").exists()
        train(cfg, resume=resume, force=not resume and run_dir.exists(), run_dir=run_dir, callbacks=[Report(i)])
        trained_last = i == len(dirs) - 1
    if not trained_last:  # every seed had finished before: the objective is reported here
        value, per_seed = objective_of(sweep, dirs)
        tune.report({"running": value, "env_steps": sweep.trial_steps, "objective": value,
                     "per_seed": json.dumps(dict(zip(map(str, sweep.seeds), per_seed))), **run_stats(dirs)})


def _no_space(trial) -> None:
    """OptunaSearch's define-by-run space; SweepSearch.suggest samples the sweep's space itself."""
    return None


def _searcher(sweep, study, log):
    """OptunaSearch over the sweep's space and study, telling Optuna the trials' states as softac names them."""
    from optuna.trial import TrialState
    from ray.tune.search.optuna import OptunaSearch

    from softac.sweep import make_sampler, trial_line

    class SweepSearch(OptunaSearch):
        def suggest(self, trial_id):
            if trial_id not in self._ot_trials:
                self._ot_trials[trial_id] = self._ot_study.ask()
            ot = self._ot_trials[trial_id]
            settings = sweep.space.sample(ot)
            root = ot.user_attrs.get("resumes", ot.number)
            ot.set_user_attr("settings", settings)
            ot.set_user_attr("run_dir", f"trials/{root:03d}")
            ot.set_user_attr("ray", True)
            return {"settings": settings, "root": root}

        def on_trial_result(self, trial_id, result):
            self._ot_trials[trial_id].report(result["running"], int(result["env_steps"]))

        def on_trial_complete(self, trial_id, result=None, error=False):
            if trial_id in self._completed_trials:
                return
            ot = self._ot_trials[trial_id]
            result = result or {}
            for key in ("env_steps", "wall_time_s", "steps_per_s"):
                if key in result:
                    ot.set_user_attr(key, result[key])
            if "per_seed" in result:
                ot.set_user_attr("per_seed", json.loads(result["per_seed"]))
            if error:
                ot.set_user_attr("error", "the Ray trial failed (its log is under SWEEP_DIR/ray)")
                state, value = TrialState.FAIL, None
            elif "objective" in result and math.isfinite(result["objective"]):
                state, value = TrialState.COMPLETE, result["objective"]
            else:  # ASHA stopped it at this report
                ot.set_user_attr("pruned_at", int(result.get("env_steps", 0)))
                ot.set_user_attr("last_value", result.get("running", math.nan))
                state, value = TrialState.PRUNED, None
            self._ot_study.tell(ot, value, state=state)
            self._completed_trials.add(trial_id)
            log(trial_line(self._ot_study._storage.get_trial(ot._trial_id)))

    mode = "max" if sweep.objective.direction == "maximize" else "min"
    return SweepSearch(space=_no_space, metric="running", mode=mode, sampler=make_sampler(sweep, len(study.trials)),
                       storage=study._storage, study_name=sweep.study_name), mode


def _interrupted_ray_trials(study) -> None:
    """Trials an earlier Ray driver left running (Ctrl-C, a lost driver) are failed as interrupted, to be queued
    again."""
    from optuna.trial import TrialState

    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if t.user_attrs.get("ray"):
            study._storage.set_trial_user_attr(t._trial_id, "interrupted", True)
            study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)


def sweep_on_ray(sweep, address: str | None, until: int, concurrent: int | None, cpus_per_trial: int, log=print) -> None:
    """Run the sweep's trials up to ``until`` (counted as :func:`softac.sweep.counted` does) as Ray Tune trials."""
    if isinstance(cpus_per_trial, bool) or not isinstance(cpus_per_trial, int) or cpus_per_trial < 1:
        raise C.ConfigError(f"--cpus-per-trial: an integer >= 1, got {cpus_per_trial!r}")
    ray = require_ray()
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler

    from softac.sweep import counted, open_study, requeue_interrupted, waiting

    started = connect(address)
    try:
        study = open_study(sweep, heartbeat=False)
        _interrupted_ray_trials(study)
        requeue_interrupted(study)
        samples = max(0, until - counted(study)) + waiting(study)
        if samples == 0:
            return
        searcher, mode = _searcher(sweep, study, log)
        p = sweep.pruner
        scheduler = FIFOScheduler() if p["name"] == "none" else ASHAScheduler(
            time_attr="env_steps", metric="running", mode=mode, max_t=sweep.trial_steps,
            grace_period=p["min_resource"] if isinstance(p.get("min_resource"), int) and p["min_resource"] > 0
            else p.get("warmup_steps") or sweep.base_cfg.run.eval_every,
            reduction_factor=p.get("reduction_factor", 4))
        # Absolute paths: each trial runs in a directory of Ray's, maybe on another machine.
        remote = dataclasses.replace(sweep, out_dir=sweep.out_dir.resolve())
        trainable = tune.with_resources(tune.with_parameters(_trial, sweep=remote), {"cpu": cpus_per_trial})
        tuner = tune.Tuner(trainable, tune_config=tune.TuneConfig(
            search_alg=searcher, scheduler=scheduler, num_samples=samples, max_concurrent_trials=concurrent),
            run_config=tune.RunConfig(name=sweep.study_name, storage_path=str((sweep.out_dir / "ray").resolve()),
                                      verbose=0))
        tuner.fit()
    finally:
        if started:
            ray.shutdown()
