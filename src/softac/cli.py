"""The ``softac`` command: train, eval, video, plot, presets, keys."""

from __future__ import annotations

import argparse
import dataclasses
import errno
import os
import re
import select
import shlex
import signal
import sys
import threading
import typing
from pathlib import Path

from softac import config as C
from softac.envs.tasks import (FAMILIES, LEGACY_METRICS, replays_one_episode, test_example, vision_key,
                               without_features)
from softac.store import RunDirInUse, WriteError, name_problem
from softac.train.checkpoint import CheckpointError, find_checkpoint


def cmd_train(args) -> None:
    from softac.train.loop import NonFiniteLoss, resume_config, sigterm_as_sigint, train

    target = Path(args.target)
    snapshot = None
    if args.resume and target.is_file() and target.suffix != ".yaml" and target.suffix != ".yml":
        # `softac train --resume SNAPSHOT --run-dir NEW [overrides]`: a portable snapshot, in a new directory.
        from softac.train.snapshot import load_snapshot

        if not args.run_dir:
            raise C.ConfigError(f"--resume {target} is a file: a snapshot goes on in a new run directory, so add "
                                f"--run-dir NEW (to continue a run directory, give the directory)")
        snapshot = load_snapshot(target)
        try:
            saved = C.from_dict(snapshot["config"])
        except C.ConfigError as e:
            raise CheckpointError(f"the config in {target} does not build ({e})") from None
        cfg = C.from_dict(C.apply_overrides(C.to_dict(saved), args.overrides))
        run_dir = Path(args.run_dir)
        if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
            raise C.ConfigError(f"--run-dir {run_dir} exists and is not empty: a snapshot goes on in a new run "
                                f"directory; give one that does not exist yet")
        print(f"resuming {snapshot['snapshot']['run']} from its snapshot at step {snapshot['step']:,} in {run_dir}")
    elif args.resume and target.is_dir():
        # `softac train --resume RUN_DIR [overrides]`: the run's own config, overrides for its length.
        run_dir = target
        if args.run_dir and Path(args.run_dir).resolve() != target.resolve():
            raise C.ConfigError(f"--resume {target} goes on in {target}, but --run-dir names {args.run_dir}; "
                                f"drop --run-dir (or give the same directory)")
        saved, note = resume_config(run_dir)
        cfg = C.from_dict(C.apply_overrides(C.to_dict(saved), args.overrides))
        if note:
            print(note, file=sys.stderr)
    else:
        raw = C.load_raw(args.target)
        # Only a comparison, no run of its own (a saved run config carries an empty one; report000-racing
        # is a run and a comparison): training it would silently train the defaults.
        if raw.get("compare") and not any(k in raw for k in ("env", "algo")):
            raise C.ConfigError(f"{args.target} is a comparison of several runs: `softac compare {args.target}`")
        if isinstance(raw.get("sweep"), dict):
            raise C.ConfigError(f"{args.target} is a sweep of many runs: `softac sweep {args.target}` (its best trial's "
                                f"config, best.yaml in the sweep directory, trains with `softac train`)")
        cfg = C.load_config(args.target, args.overrides)
        run_dir = Path(args.run_dir) if args.run_dir else None
        if args.resume and run_dir is None:
            if cfg.run.name is None:
                raise C.ConfigError("--resume needs the run: `softac train --resume RUN_DIR`, or set run.name")
            run_dir = Path(cfg.run.out_dir) / cfg.run.name
    old_term = sigterm_as_sigint()  # a scheduler's or `kill`'s stop is handled as Ctrl-C: message, checkpoint
    try:
        res = train(cfg, resume=args.resume and snapshot is None, force=args.force, run_dir=run_dir,
                    snapshot=snapshot, callbacks=[_command_recorder(args.typed)])
    except NonFiniteLoss as e:
        raise SystemExit(f"error: {e}")
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    from softac.train.evaluate import format_eval

    print(f"run: {res.run_dir}")
    print(f"{res.steps} env steps in {res.wall_time:.0f}s ({res.steps_per_second:.0f} steps/s)")
    print(f"final eval: {format_eval(res.final_eval)}")


COMMANDS = "commands.txt"
"""``RUN/commands.txt``: each ``softac train`` command that trained in the run, as typed (a resume adds a line;
``--force`` starts it again), which ``softac report`` shows as how the run was made."""


def _record_command(run_dir: Path, command: str) -> None:
    from softac.store import atomic_write

    path = Path(run_dir) / COMMANDS
    atomic_write(path, (path.read_text() if path.is_file() else "") + command + "\n")


def _command_recorder(command: str):
    """A training callback that records ``command`` in the run once this process trains in it (never in a run
    directory it was refused)."""
    from softac.callbacks import Callback

    class RecordCommand(Callback):
        def on_training_start(self, trainer):
            _record_command(trainer.run_dir, command)

    return RecordCommand()


def cmd_snapshot(args) -> None:
    from softac.train.snapshot import describe, write_policy, write_snapshot

    if args.policy or args.best:
        out, meta = write_policy(args.run, args.out, force=args.force, best=args.best)
        print(f"{'best' if args.best else 'final'} policy of {meta['run']} at step {meta['step']:,} written to {out} "
              f"({out.stat().st_size / 2**10:.0f} KB, the actor alone): `softac eval {out}`, `softac video {out}`")
        return
    out, meta = write_snapshot(args.run, args.out, force=args.force)
    print(describe(meta, out))


def _import_env_modules(args) -> None:
    """``--import`` for the commands that open a saved run (its config may not name the modules)."""
    from softac.envs.make import import_env_modules

    import_env_modules(args.imports)


def _run_settings(args):
    """The command's run settings (``run.threads=1``, ``run.device=...``), applied; its ``overrides`` keep the
    rest (env.* settings to test on)."""
    from softac.policy import split_run_settings, use_run_settings

    run, args.overrides = split_run_settings(getattr(args, "overrides", []))
    use_run_settings(run)
    return run


def cmd_eval(args) -> None:
    _import_env_modules(args)
    from softac.policy import load_learner
    from softac.train.evaluate import evaluate, format_eval

    run = _run_settings(args)
    cfg, algo, state = load_learner(args.run, run.device, best=args.best)
    if args.best:
        _check_not_picked_on(state, args)
    env = _tested_env(cfg, state, args.overrides)
    res = evaluate(algo.actor, env, args.episodes, args.seed, device=run.device, deterministic=not args.stochastic)
    which = "best policy (best.pt)" if args.best else "policy"
    on = (f" on {env.id}" if env.id != cfg.env.id else "") + (f" with {' '.join(args.overrides)}"
                                                               if args.overrides else "")
    print(f"{cfg.env.id} {cfg.algo.name} {which} at {state['step']} env steps{on}: {format_eval(res)}")
    replays = replays_one_episode(env)
    if replays and not args.stochastic and args.episodes > 1:
        why, instead = replays
        print(f"({why}, and the deterministic policy: the {args.episodes} episodes replay one; --stochastic samples "
              f"the policy, {instead})")


def _tested_env(cfg, state: dict, overrides):
    """The run's env with the command's ``env.*`` overrides, checked against the run's saved env spec."""
    from softac.policy import env_under_test, run_spec

    return env_under_test(cfg, run_spec(state, cfg), overrides) if overrides else cfg.env


def _check_not_picked_on(state: dict, args) -> None:
    """A test of best.pt on the episodes that picked it would report the luck of the pick: refused in one line."""
    picked = (state.get("eval") or {}).get("seeds")
    if picked and args.seed <= picked[1] and picked[0] <= args.seed + args.episodes - 1:
        raise C.ConfigError(f"--seed {args.seed} with --episodes {args.episodes} tests best.pt on episode seeds "
                            f"{args.seed}..{args.seed + args.episodes - 1}, which include those it was picked on "
                            f"({picked[0]}..{picked[1]}); give a --seed outside them (the default {C.TEST_SEED} is)")


def _beside_run(args, name: str) -> Path:
    """``--out``, or ``name`` beside the run (its directory, or the checkpoint file's folder)."""
    if args.out:
        return Path(args.out)
    run = find_checkpoint(args.run).parent  # a missing run is said as such, not as an unwritable output
    return run / name


def check_out(path: Path, what: str = "--out", folder: bool = False, suffixes: tuple[str, ...] = ()) -> Path:
    """Refuse, before any work, an output that could not be written: one line naming it and what is valid. A file
    goes into an existing folder (a typo in it makes no new folders); a folder may be new, in an existing one."""
    too_long = name_problem(path)
    if too_long:
        raise C.ConfigError(f"{what} {path}: {too_long}; give a shorter one")
    try:
        path.exists()
    except PermissionError:  # a folder on the way that this user may not look into (chmod 000)
        raise C.ConfigError(f"{what} {path}: not writable (permission denied: a folder on its path cannot be "
                            f"opened); give a path you can write") from None
    if path.is_dir() != folder and path.exists():
        raise C.ConfigError(f"{what} {path}: is a {'file' if folder else 'directory'}; give a "
                            f"{'folder' if folder else 'file path'}")
    if suffixes and path.suffix.lower() not in suffixes:
        raise C.ConfigError(f"{what} {path}: expected a file ending in {', '.join(suffixes)}")
    parent = path if path.is_dir() else path.parent
    if not parent.is_dir():
        why = f"{parent} is a file, not a folder" if parent.exists() else f"there is no folder {parent}"
        raise C.ConfigError(f"{what} {path}: {why}; give a path in an existing folder")
    # As this process may write (its effective ids and capabilities), not as its real user could.
    eff = os.access in os.supports_effective_ids
    if (not os.access(parent, os.W_OK | os.X_OK, effective_ids=eff)
            or (path.is_file() and not os.access(path, os.W_OK, effective_ids=eff))):
        raise C.ConfigError(f"{what} {path}: not writable (permission denied); give a path you can write")
    return path


def cmd_video(args) -> None:
    _import_env_modules(args)
    from softac.policy import load_learner
    from softac.video import record

    run = _run_settings(args)
    out = check_out(_beside_run(args, "video-best.mp4" if args.best else "video.mp4"), suffixes=(".mp4", ".gif"))
    cfg, algo, state = load_learner(args.run, run.device, best=args.best)
    info = record(algo.actor, _tested_env(cfg, state, args.overrides), out, args.episodes, args.seed, args.fps,
                  device=run.device)
    if info["note"]:
        print(info["note"], file=sys.stderr)
    print(f"wrote {info['path']} ({info['frames']} frames, returns {', '.join(f'{r:.1f}' for r in info['returns'])})")


def cmd_plot(args) -> None:
    from softac.plot import plot_runs, plot_terms

    from matplotlib.backend_bases import FigureCanvasBase

    if args.terms and len(args.runs) != 1:
        raise C.ConfigError(f"--terms draws one run's policy, got {len(args.runs)} runs; give one run directory")
    if args.terms:
        _import_env_modules(args)
        if args.out is None:  # beside the run; a missing run is said as such, not as an unwritable output
            args.out = str(find_checkpoint(args.runs[0]).parent / "terms.png")
    out_path = Path(args.out or "curves.png")
    check_out(out_path, suffixes=tuple(f".{s}" for s in FigureCanvasBase.get_supported_filetypes()))
    try:
        if args.terms:
            out = plot_terms(args.runs[0], out_path, args.seed, args.title)
        else:
            out = plot_runs(args.runs, out_path, args.title, labels=args.labels, metrics=args.metric)
    except FileNotFoundError as e:
        raise C.ConfigError(str(e)) from None
    print(f"wrote {out}")


def cmd_presets(args) -> None:
    paths = C.preset_paths()
    # The packaged sweep files too (`softac sweep NAME`), marked as such: `softac train` does not run them.
    sweeps = {p.stem: p for p in sorted((C.EXPERIMENTS_DIR / "sweeps").glob("*.yaml"), key=lambda p: p.stem)}
    width = max(map(len, [*paths, *sweeps])) if paths or sweeps else 0
    for name, path, tag in [*((n, n, "") for n in paths), *((n, str(p), "(softac sweep) ") for n, p in sweeps.items())]:
        try:
            desc = C.load_raw(path).get("description", "")
        except C.ConfigError as e:
            desc = f"(broken: {e})"
        print(f"{name:<{width}}  {tag}{desc}")


def cmd_keys(args) -> None:
    sections = {"env": C.EnvConfig, **{f"env.{name}": cls for name, cls in C.TASK_OPTIONS.items()},
                "env.pomdp": C.PomdpConfig, "buffer": C.BufferConfig, "run": C.RunConfig,
                **{f"algo ({name})": cls for name, cls in C.ALGO_CONFIGS.items()}}
    for title, cls in sections.items():
        prefix = title.split()[0]
        print(f"[{title}]")
        docs, hints = C.field_docs(cls), typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            valid = C.range_text(f.metadata)
            print(f"  {prefix}.{f.name} = {default!r}  ({C.describe(hints[f.name])}{f'; valid: {valid}' if valid else ''})"
                  f"\n      {docs.get(f.name, '')}")


def cmd_export(args) -> None:
    _import_env_modules(args)
    from softac.export import export_onnx
    from softac.policy import RUN_SETTINGS

    _run_settings(args)  # threads; the ONNX graph is traced and checked on the CPU whatever run.device says
    if args.overrides:
        raise C.ConfigError(f"export: {' '.join(args.overrides)}: export takes run settings only "
                            f"({', '.join(RUN_SETTINGS)}); the actor is exported as the run trained it")

    info = export_onnx(args.run, check_out(_beside_run(args, "actor-best.onnx" if args.best else "actor.onnx"),
                                           suffixes=(".onnx",)),
                       best=args.best)
    print(f"wrote {info['path']}: actor + encoder, {info['parameters']} parameters, inputs {', '.join(info['inputs'])}; "
          f"onnxruntime matches PyTorch to {info['max_abs_diff']:.1e}")


def cmd_inspect(args) -> None:
    _import_env_modules(args)
    from softac.inspect import inspect_run, inspect_vit

    if args.vit is not None:
        # A backbone alone (softac pretrain dino's weights, published DINO ones, or random): its attention heads.
        if args.run is not None:
            raise C.ConfigError(f"inspect: give a run or --vit, not both ({args.run}, --vit {args.vit})")
        vit = None if args.vit == "random" else args.vit
        out = check_out(Path(args.out or (Path(vit).parent if vit else Path(".")) / "attention"), folder=True)
        paths = inspect_vit(vit, out, args.frames, args.data, args.arch, args.vit_size, args.seed)
    else:
        if args.run is None:
            raise C.ConfigError("inspect: give a run directory (or checkpoint), or --vit WEIGHTS for a backbone alone")
        paths = inspect_run(args.run, args.frames, check_out(_beside_run(args, "inspect"), folder=True), args.seed)
    print(f"wrote {len(paths)} PNGs to {paths[0].parent}")


def cmd_pretrain(args) -> None:
    from softac.pretrain import config as P
    from softac.pretrain.run import pretrain_dino, resumed_config
    from softac.train.loop import sigterm_as_sigint

    if args.keys:
        print(P.keys_text())
        return
    if args.resume:
        run_dir = Path(args.resume)
        if args.config is not None:
            raise C.ConfigError(f"--resume {run_dir} goes on with the run's own config.yaml; drop {args.config} "
                                f"(key=value overrides may change {', '.join(sorted(P.RESUMABLE))})")
        cfg = resumed_config(run_dir, args.overrides)
    else:
        cfg = P.load(args.config, args.overrides)
        run_dir = Path(cfg.out_dir)
    old_term = sigterm_as_sigint()
    try:
        res = pretrain_dino(cfg, resume=bool(args.resume), force=args.force, until=args.until, run_dir=run_dir)
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    print(f"run: {res.run_dir}")
    print(f"step {res.step} of {res.total_steps}: DINO loss {res.first_loss:.4f} -> {res.last_loss:.4f} "
          f"({res.images_per_second:.1f} frames/s)")
    if res.step == res.total_steps:
        print(f"weights: {res.weights} ({vision_key('vit_path')}={res.weights} {vision_key('vit_arch')}={cfg.arch})")
    else:
        print(f"stopped at step {res.step}; `softac pretrain dino --resume {res.run_dir}` goes on")


def cmd_probe(args) -> None:
    from softac.pretrain.config import DinoConfig
    from softac.pretrain.frames import FrameSet, collect
    from softac.probe import probe, table

    if not args.vit and not args.run:
        raise C.ConfigError("probe: name at least one encoder: --vit WEIGHTS (or --vit random) and/or --run RUN_DIR")
    if args.episodes and not args.replay:
        raise C.ConfigError("probe: --episodes N picks the last episodes of --replay RUN's frames; give --replay")
    if args.replay and args.data:
        raise C.ConfigError("probe: --replay RUN and --data FILE are two sources of frames; give one")
    if args.replay:
        from softac.pretrain.frames import from_replay

        fs = from_replay(args.replay)
        if args.episodes:
            fs = fs.last_episodes(args.episodes)
    elif args.data and Path(args.data).exists():
        fs = FrameSet.load(args.data)
    else:
        if args.data:  # refused before the frames are collected, not after
            check_out(Path(args.data), "--data", suffixes=(".npz",))
        env = DinoConfig().env
        if args.run:
            from softac.train.checkpoint import load_checkpoint

            env = C.from_dict(load_checkpoint(args.run[0])["config"]).env
            # The frames alone: the run's frozen ViT (if any) is run on them by the probe, not by the env per step.
            env = without_features(env)
        fs = collect(env, args.collect, "scripted", args.seed, args.episode_steps)
        if args.data:
            fs.save(check_out(Path(args.data), "--data", suffixes=(".npz",)))
    encoders = [("vit", None if v == "random" else v) for v in args.vit] + [("run", r) for r in args.run]
    rows = probe(fs, encoders, tuple(args.targets), args.held_out, args.seed, args.stack,
                 vit_options={"arch": args.arch, "block": args.vit_block, "pool": args.vit_pool,
                              "image_size": args.vit_size})
    from softac.pretrain.frames import split_episodes

    fit, held = split_episodes(fs, args.held_out, args.seed)
    text = table(rows, tuple(args.targets), len(fit), len(held), fs.source)
    print(text)
    if args.out:
        from softac.store import atomic_write

        atomic_write(check_out(Path(args.out), suffixes=(".md",)), text)
        print(f"wrote {args.out}")


def cmd_compare(args) -> None:
    from softac.compare import compare

    if args.out_dir:
        check_out(Path(args.out_dir), "--out-dir", folder=True)
    try:
        out, failed = compare(args.experiment, args.overrides, args.jobs, args.out_dir, args.seeds,
                              learners=args.learners, ray=args.ray, command=args.typed)
    except KeyboardInterrupt:
        raise SystemExit("interrupted; every run keeps its last checkpoint and the same `softac compare` "
                         "command resumes them (finished runs are skipped)") from None
    print(f"wrote {', '.join(str(p) for p in out.values())}")
    print(out["md"].read_text())
    if failed:
        raise SystemExit(f"error: {len(failed)} runs did not finish (the lines above say which a signal stopped at "
                         f"their checkpoints and which failed; logs in {out['md'].parent / 'jobs'}); run the same "
                         f"command again to resume them")


def _sweep_command(args) -> str:
    """The command line as the sweep's tables quote it."""
    parts = ["softac sweep", args.sweep_file, *args.overrides]
    for flag, value in (("--jobs", args.jobs if args.jobs != 1 else None), ("--n-trials", args.n_trials),
                        ("--max-total-trials", args.max_total_trials), ("--storage", args.storage),
                        ("--out-dir", args.out_dir)):
        parts += [flag, str(value)] if value is not None else []
    if args.ray is not None:
        parts += ["--ray"] + ([] if args.ray == "local" else [args.ray])
    return " ".join(parts)


def cmd_sweep(args) -> None:
    from softac.sweep import WorkersFailed, load_sweep, run_worker, sweep, trial_threads
    from softac.train.loop import sigterm_as_sigint

    old_term = sigterm_as_sigint()  # a `kill` stops the running trial at a whole step, with its checkpoint
    try:
        if args.worker is not None:
            # One of `softac sweep --jobs N`'s processes: it runs trials; the first process prints and writes tables.
            sw = load_sweep(args.sweep_file, args.overrides)
            run_worker(sw, args.until, args.worker, trial_threads(sw, args.jobs))
            return
        out = sweep(args.sweep_file, args.overrides, args.jobs, args.n_trials, args.max_total_trials, args.storage,
                    args.out_dir, args.ray, args.cpus_per_trial, command=_sweep_command(args))
    except WorkersFailed as e:
        raise SystemExit(f"error: {e}") from None
    except KeyboardInterrupt:
        raise SystemExit("interrupted; the running trial kept its checkpoint, and the same `softac sweep` command "
                         "goes on with it (finished trials are kept in the storage)") from None
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    print(f"wrote {', '.join(str(p) for p in out.values())}")
    print(out["md"].read_text())


def cmd_report(args) -> None:
    from softac.report import make_report

    out = make_report(args.dir, args.out)
    print(f"wrote {out['html']} and {out['md']}")


def at_least(lo: int, hi: int | None = None):
    """An argparse ``type``: a whole number >= ``lo`` (and <= ``hi``, where work grows with it). Anything else is
    argparse's one error line (after the usage), naming the option, before any work starts."""
    valid = f"a whole number >= {lo}" if hi is None else f"a whole number from {lo} to {hi:,}"

    def whole_number(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {valid}, got {text!r}") from None
        if n < lo or (hi is not None and n > hi):
            raise argparse.ArgumentTypeError(f"{n} is out of range; valid: {valid}")
        return n
    return whole_number


def fraction(text: str) -> float:
    """An argparse ``type``: a number strictly between 0 and 1."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a fraction between 0 and 1, got {text!r}") from None
    if not 0.0 < x < 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction strictly between 0 and 1, got {text!r}")
    return x


COUNT = at_least(1)  # episodes, frames, frames per second, CPUs
EPISODES = at_least(1, 1_000_000)  # episodes to run: a test must end
SEED = at_least(0)   # numpy's rule: a seed is a non-negative integer


def _imports_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                   help="import MODULE first (it registers your env); repeatable. For train and compare the same "
                        "as env.imports=[MODULE, ...], so the run's config keeps it")


def _best_option(p: argparse.ArgumentParser, default_out: str | None = None) -> None:
    p.add_argument("--best", action="store_true", help="the best policy the run passed through (RUN/best.pt, written at "
                   "each evaluation that beat the best so far) instead of the final checkpoint"
                   + (f"; the default --out is then {default_out}" if default_out else ""))


ENV_OVERRIDES_HELP = ("env.* key=value: test on other env settings than the run trained on, e.g. "
                      "{}={} (only settings that keep the run's observation and action spaces); "
                      "also run.threads, run.device, run.progress, run.flush_denormal").format(*test_example())


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="softac", description="Soft Actor-Critic and its baselines for continuous control.")
    p.add_argument("--version", action="version", version=f"softac {_version()}")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a preset or YAML file, with key=value overrides")
    t.add_argument("target", help="preset name (softac presets), YAML file, or with --resume a run directory")
    t.add_argument("overrides", nargs="*", help="key=value, e.g. algo.batch_size=512 run.seed=3")
    t.add_argument("--resume", action="store_true", help="continue the run from its last checkpoint (TARGET: its run "
                   "directory), or from a portable snapshot (TARGET: the file, with --run-dir NEW)")
    t.add_argument("--force", action="store_true", help="overwrite an existing run directory")
    t.add_argument("--run-dir", help="run directory (default runs/<env>__<algo>__<seed>__<time>)")
    _imports_option(t)
    t.set_defaults(fn=cmd_train)

    sn = sub.add_parser("snapshot", help="write a run's portable snapshot (its checkpoint without the replay, and its "
                        "logs: a few MB) that `softac train --resume FILE --run-dir NEW` continues on any machine")
    sn.add_argument("run", help="run directory")
    sn.add_argument("--out", required=True, help="the snapshot file to write (e.g. results/NAME.pt)")
    sn.add_argument("--force", action="store_true", help="replace --out if it exists")
    sn.add_argument("--policy", action="store_true", help="write the final policy alone (the actor, no critic, "
                    "optimiser or replay) for `softac eval`/`video`/`export` FILE, instead of a snapshot to resume")
    sn.add_argument("--best", action="store_true", help="with --policy: best.pt's policy instead of the final one")
    sn.set_defaults(fn=cmd_snapshot)

    e = sub.add_parser("eval", help="evaluate a run's policy: mean ± std, min, max return and success rate")
    e.add_argument("run", help="run directory or checkpoint file")
    e.add_argument("overrides", nargs="*", help=ENV_OVERRIDES_HELP)
    e.add_argument("--episodes", type=EPISODES, default=100)
    e.add_argument("--seed", type=SEED, default=C.TEST_SEED, help="first episode seed (the default's episodes never "
                   "share a seed with the evaluations during training, which pick best.pt)")
    e.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean action")
    _best_option(e)
    _imports_option(e)
    e.set_defaults(fn=cmd_eval)

    v = sub.add_parser("video", help="write an mp4 or gif of the policy")
    v.add_argument("run", help="run directory or checkpoint file")
    v.add_argument("overrides", nargs="*", help=ENV_OVERRIDES_HELP)
    v.add_argument("--out", help="output file, .mp4 or .gif (default RUN/video.mp4)")
    v.add_argument("--episodes", type=EPISODES, default=1)
    v.add_argument("--seed", type=SEED, default=0)
    v.add_argument("--fps", type=COUNT, default=50)
    _best_option(v, "RUN/video-best.mp4")
    _imports_option(v)
    v.set_defaults(fn=cmd_video)

    pl = sub.add_parser("plot", help="PNG learning curves (mean ± std over seeds) against steps and wall time")
    pl.add_argument("runs", nargs="+", help="run directories")
    pl.add_argument("--out", help="output image (default curves.png; with --terms RUN/terms.png)")
    pl.add_argument("--title")
    pl.add_argument("--labels", nargs="+", help="one legend label per curve, in the order of the runs' groups "
                    "(the seeds of one setting are one curve); default: the config keys that differ")
    pl.add_argument("--metric", action="append", metavar="COLUMN", help="a row of curves of this column of the runs' "
                    f"eval.csv, e.g. {', '.join(m.name for m in LEGACY_METRICS)}; repeatable (default: return_mean, and "
                    "success_rate for a goal task)")
    pl.add_argument("--terms", action="store_true", help="instead: every reward term of one run's task over one "
                    "evaluation episode of its policy (report 001's fig. 4a)")
    pl.add_argument("--seed", type=SEED, default=0, help="with --terms: the episode's seed")
    _imports_option(pl)
    pl.set_defaults(fn=cmd_plot)

    cp = sub.add_parser("compare", help="run learners x settings x seeds in parallel; Markdown + CSV table (mean ± "
                        "std, IQM and mean with 95 %% bootstrap intervals, P(one learner beats another)) and PNG figures")
    cp.add_argument("experiment", help="experiment YAML with a 'compare:' section, e.g. experiments/pendulum-novel.yaml")
    cp.add_argument("overrides", nargs="*", help="key=value applied to every run, e.g. run.total_steps=50000")
    cp.add_argument("--jobs", type=int, help="runs at a time, each on one thread (default: the number of cores)")
    cp.add_argument("--out-dir", help="where the runs and the table go (default: the experiment's out_dir)")
    cp.add_argument("--seeds", type=int, nargs="+", help="seeds to run instead of the "
                    "experiment's; the table still covers every seed with an evaluation")
    cp.add_argument("--learners", nargs="+", help="start only these learners' runs; the table still covers every "
                    "run with an evaluation")
    _imports_option(cp)
    cp.set_defaults(fn=cmd_compare)

    pr = sub.add_parser("presets", help="list the presets, one line each")
    pr.set_defaults(fn=cmd_presets)

    k = sub.add_parser("keys", help="list every config key with its type, default and meaning")
    k.set_defaults(fn=cmd_keys)

    ex = sub.add_parser("export", help="write the actor alone with its encoder as ONNX, checked with onnxruntime")
    ex.add_argument("run", help="run directory or checkpoint file")
    ex.add_argument("overrides", nargs="*", help="run settings that change neither the policy nor the env, e.g. "
                    "run.threads=1")
    ex.add_argument("--out", help="output .onnx file (default RUN/actor.onnx)")
    _best_option(ex, "RUN/actor-best.onnx")
    _imports_option(ex)
    ex.set_defaults(fn=cmd_export)

    ins = sub.add_parser("inspect", help="PNGs of the CNN's feature maps / the ViT's attention over the agent's frames")
    ins.add_argument("run", nargs="?", help="run directory or checkpoint file")
    ins.add_argument("--frames", type=COUNT, default=8, help="steps of the deterministic policy to picture")
    ins.add_argument("--out", help="output folder (default RUN/inspect)")
    ins.add_argument("--seed", type=SEED, default=0)
    _imports_option(ins)
    ins.add_argument("--vit", metavar="WEIGHTS", help="picture a ViT alone instead of a run: a weights directory or "
                     "file (softac pretrain dino's OUT_DIR/vit, published DINO weights), or random; each head's CLS "
                     "attention of the last block")
    ins.add_argument("--data", help="with --vit: a frames file (.npz, softac pretrain dino's frames.npz); default: "
                     "frames of the scripted driver")
    ins.add_argument("--arch", default="dino-vits16", help="with --vit random or a weights file: the backbone's shape")
    ins.add_argument("--vit-size", type=COUNT, help="with --vit: frames resized to this before the ViT "
                     f"({vision_key('vit_size')})")
    ins.set_defaults(fn=cmd_inspect)

    pt = sub.add_parser("pretrain", help="self-supervised pretraining of the agent's ViT on the task's frames")
    pts = pt.add_subparsers(dest="method", required=True)
    dn = pts.add_parser("dino", help="DINO self-distillation (Caron et al. 2021): writes OUT_DIR/vit for "
                        f"{vision_key('vit_path')}")
    dn.add_argument("config", nargs="?", help="YAML file of settings (softac pretrain dino --keys lists them)")
    dn.add_argument("overrides", nargs="*", help="key=value, e.g. arch=tiny epochs=10 data.frames=5000")
    dn.add_argument("--resume", metavar="OUT_DIR", help="go on with the run in OUT_DIR from its last checkpoint")
    dn.add_argument("--force", action="store_true", help="start the run in out_dir again, removing the old one")
    dn.add_argument("--until", type=COUNT, metavar="STEP", help="stop after STEP steps in all (checkpointed); "
                    "--resume goes on later")
    dn.add_argument("--keys", action="store_true", help="list every setting with its default and meaning")
    dn.set_defaults(fn=cmd_pretrain)

    pb = sub.add_parser("probe", help="linear probe (ridge) from frozen features to the privileged car state: "
                        "R^2 per target on held-out tracks")
    pb.add_argument("--vit", action="append", default=[], metavar="WEIGHTS", help="a ViT weights directory or "
                    "file (softac pretrain dino's OUT_DIR/vit), or random for the random-init backbone; repeatable")
    pb.add_argument("--run", action="append", default=[], metavar="RUN_DIR", help="a run whose actor's trained "
                    "image encoder (CNN, or head over frozen ViT tokens) to probe; repeatable")
    pb.add_argument("--data", help="frames file (.npz): read if it exists, else the collected frames are written "
                    "there")
    pb.add_argument("--replay", metavar="RUN_DIR", help="the frames of a run's replay buffer (saved in its "
                    "checkpoint with buffer.save_with_checkpoint=true) instead of the scripted driver's: the "
                    "agent's own frames, where a trained encoder is probed in the distribution it was trained on")
    pb.add_argument("--episodes", type=COUNT, help="with --replay: only the last N episodes of the replay (the "
                    "trained policy's, not the early exploration's)")
    pb.add_argument("--collect", type=at_least(8), default=3000, help="frames to collect with the scripted driver "
                    "when there is no --data file")
    pb.add_argument("--episode-steps", type=COUNT, default=100, help="steps per collected episode (one track and "
                    "one target speed each: held-out R^2 needs many of them)")
    pb.add_argument("--seed", type=SEED, default=1_000_000, help="seed of the collected tracks (pretraining "
                    "collects on seed 0) and of the held-out split")
    pb.add_argument("--targets", nargs="+", default=["speed", "heading_error", "lateral_offset"],
                    help="state leaves to predict ({})".format("; ".join(
                        f"{f.envs}: {', '.join(f.state_names)}" for f in FAMILIES if f.state_names)))
    pb.add_argument("--held-out", type=fraction, default=0.25, help="fraction of the episodes held out for R^2 "
                    "(at least one episode, and at least one fitted)")
    pb.add_argument("--stack", type=COUNT, default=4, help="frames per stack whose ViT tokens are probed "
                    f"(the agent's {vision_key('frame_stack')})")
    pb.add_argument("--arch", default="dino-vits16", help="backbone shape for --vit random or a weights file")
    pb.add_argument("--vit-block", type=int, default=-1, help="block whose tokens are taken "
                    f"({vision_key('vit_block')})")
    pb.add_argument("--vit-pool", type=COUNT, default=2, help="patch tokens pooled to N x N "
                    f"({vision_key('vit_pool')})")
    pb.add_argument("--vit-size", type=COUNT, help="frames resized to this before the "
                    f"ViT ({vision_key('vit_size')})")
    pb.add_argument("--out", help="also write the table to this .md file")
    pb.set_defaults(fn=cmd_probe)

    rp = sub.add_parser("report", help="one self-contained HTML page (and Markdown) of a run, comparison or sweep")
    rp.add_argument("dir", help="a run directory (softac train), a comparison's out_dir (softac compare) or a "
                    "sweep's directory (softac sweep)")
    rp.add_argument("--out", help="an .html file (the .md is written beside it) or a folder for report.html and "
                    "report.md (default: DIR)")
    rp.set_defaults(fn=cmd_report)

    sw = sub.add_parser("sweep", help="search config keys with Optuna (TPE, pruning; resumable, --jobs processes, "
                        "--ray); Markdown + CSV table, best.yaml, PNG plots")
    sw.add_argument("sweep_file", help="a YAML config with a 'sweep:' section (or a packaged sweep's name, e.g. "
                    "report004-sweep)")
    sw.add_argument("overrides", nargs="*", help="key=value applied to every trial, e.g. run.total_steps=50000")
    sw.add_argument("--jobs", type=int, default=1, help="processes sharing the storage, one trial each at a time "
                    "(with --ray: trials at a time)")
    sw.add_argument("--n-trials", type=int, help="trials this command runs at most (default: the file's n_trials)")
    sw.add_argument("--max-total-trials", type=int, help="trials in the storage in all, finished or running "
                    "(default: the file's max_total_trials, else n_trials, so the same command resumes)")
    sw.add_argument("--storage", help="sqlite (SWEEP_DIR/sweep.db, the default), journal (SWEEP_DIR/sweep.journal), "
                    "an Optuna storage URL or a .db / .journal file")
    sw.add_argument("--out-dir", help="the sweep directory (default: the file's out_dir, else runs/<file name>)")
    sw.add_argument("--cpus-per-trial", type=COUNT, default=1, help="with --ray: CPUs (= torch threads) per trial")
    sw.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    sw.add_argument("--until", type=int, help=argparse.SUPPRESS)
    for ray_parser in (sw, sub.choices["compare"]):
        ray_parser.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                                help="run on Ray: the cluster at ADDRESS (host:port, ray://host:port, auto), or a "
                                "local Ray when no address is given (pip install 'softac[ray]')")
    sw.set_defaults(fn=cmd_sweep)
    return p


# the subcommands with a key=value `overrides` positional (eval and video: env.* settings to test on)
_OVERRIDE_COMMANDS = ("train", "compare", "sweep", "pretrain", "eval", "video", "export")
_OVERRIDE = re.compile(r"[A-Za-z_][\w-]*(\.[\w-]+)*=")


def _one_value_options(p: argparse.ArgumentParser) -> set[str]:
    """Every option, in every subcommand, that takes exactly one value (`--jobs 1`, `--out-dir d`)."""
    opts: set[str] = set()
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sp in a.choices.values():
                opts |= _one_value_options(sp)
        elif a.option_strings and a.nargs is None:
            opts.update(a.option_strings)
    return opts


def parse_args(argv=None) -> argparse.Namespace:
    """The command's arguments. key=value overrides may stand anywhere after the command, also after the flags and
    after a list option (`softac compare FILE --seeds 0 1 run.total_steps=5000`): argparse alone takes a positional
    list in one piece and lets `--seeds`/`--learners` swallow what follows them. A key=value right after a one-value
    option (`--out-dir a=b`) stays that option's value."""
    p = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    takes_value = _one_value_options(p)
    overrides, rest = [], []
    # Only the commands that take overrides have key=value pulled out (`softac plot --labels alpha=0.2` is a label).
    takes_overrides = bool(argv) and argv[0] in _OVERRIDE_COMMANDS
    for i, tok in enumerate(argv):
        follows_option = i > 0 and argv[i - 1] in takes_value
        (overrides if takes_overrides and i > 0 and not follows_option and _OVERRIDE.match(tok) else rest).append(tok)
    args = p.parse_args(rest)
    args.typed = "softac " + shlex.join(argv)  # the command as typed, which tables and reports quote
    if getattr(args, "imports", None):
        if hasattr(args, "overrides") and args.command not in ("eval", "video", "export"):
            # train, compare: into the config, so resumes and subprocesses see them (eval imports them itself)
            overrides.append(f"env.imports=[{', '.join(args.imports)}]")
    if overrides:
        args.overrides = [*args.overrides, *overrides]
    return args


def given_once(overrides: list[str]) -> None:
    """Say which value wins where the command line gives a key twice (`run.seed=1 ... run.seed=2`): the last, as
    a later override of a preset's key wins, said in a line on stderr so that the other is not thought used."""
    seen: dict[str, list[str]] = {}
    for text in overrides:
        seen.setdefault(text.split("=", 1)[0].strip(), []).append(text)
    for key, texts in seen.items():
        if len(texts) > 1:
            print(f"note: {key} is given {len(texts)} times on the command line ({', '.join(texts)}); the last, "
                  f"{texts[-1]}, is used", file=sys.stderr)


def _version() -> str:
    """The installed distribution's version (the package's own where it is run from a checkout)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("softac")
    except PackageNotFoundError:
        from softac.version import __version__

        return __version__


# The optional extras (pyproject's [project.optional-dependencies]) by the top-level module they provide.
EXTRAS = {"onnxruntime": "export", "onnx": "export", "transformers": "vision", "safetensors": "vision",
          "optuna": "sweep", "ray": "ray", "stable_baselines3": "bench", "sb3_contrib": "bench"}


def missing_extra(e: ImportError) -> str | None:
    """The line for an optional dependency that is not installed: what is missing and the install that fixes it."""
    name = (getattr(e, "name", None) or "").split(".")[0]
    if name not in EXTRAS:
        return None
    return f"{name} is not installed (an optional dependency): pip install 'softac[{EXTRAS[name]}]'"


def _stdout_closed() -> bool:
    """Whether the reader of stdout has gone (`softac keys | head`): a pipe with no reader polls as an error.
    A broken pipe to an env's worker process is not that, and keeps its traceback."""
    try:
        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poll.poll(0))
    except (AttributeError, OSError, ValueError):  # no poll() (Windows), or stdout is no file
        return False


PATH_ERRORS = {getattr(errno, name) for name in ("EACCES", "EPERM", "EROFS", "ENAMETOOLONG", "ENOTDIR", "EISDIR",
                                                  "ENOENT", "ENOSPC", "EDQUOT", "EFBIG") if hasattr(errno, name)}


def main(argv=None) -> int:
    """The ``softac`` command (``argv`` None: the process's own arguments, as the console script calls it)."""
    try:
        return _main(argv)
    except KeyboardInterrupt:  # a second Ctrl-C while the first one's stop was being handled or cleaned up
        code = 130
        print("interrupted again: stopped at once; the last checkpoint is intact", file=sys.stderr)
    finally:
        if argv is None and threading.current_thread() is threading.main_thread():
            # The command is over: a further Ctrl-C while the interpreter exits (env workers joined, files closed)
            # is ignored rather than printed as a traceback from the exit handlers.
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    return code


def _main(argv=None) -> int:
    args = parse_args(argv)
    try:
        if argv is None:  # as typed; a program's list of overrides (a base, then changes) means the last, as ever
            given_once(getattr(args, "overrides", None) or [])
        args.fn(args)
        sys.stdout.flush()  # a closed pipe shows here, not at exit where nothing can catch it
    except BrokenPipeError:
        if not _stdout_closed():
            raise
        # The reader took what it wanted. The output still buffered goes nowhere instead of raising again at exit;
        # 141 = 128 + SIGPIPE, what a shell reports for a writer its pipe's reader left.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (C.ConfigError, CheckpointError, ValueError, WriteError, RunDirInUse) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        # A location the command cannot write (read-only, permission denied, /proc, a name too long) that no check
        # before the work could see: one line naming it, as the checks' own.
        if e.errno not in PATH_ERRORS or not e.filename:
            raise
        print(f"error: cannot write {e.filename}: {e.strerror} (errno {e.errno}); give a location you can write",
              file=sys.stderr)
        return 2
    except ImportError as e:
        line = missing_extra(e)
        if line is None:
            raise
        print(f"error: softac {args.command}: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        if getattr(e, "signum", None):  # softac.train.loop.Interrupted: stopped at a whole step, checkpointed
            print(e, file=sys.stderr)
            return 128 + e.signum
        print("interrupted; the last checkpoint is intact (resume with `softac train --resume RUN_DIR`)", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
