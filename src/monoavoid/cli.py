"""The `monoavoid` command: parses arguments, builds a config, calls one library function. No logic here."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import monoavoid  # sets MUJOCO_GL before anything imports mujoco
from monoavoid.contingency.expert import canonical_expert
from monoavoid.system.systems import ASTARS, DEPTHS, EXPERTS, SHIELDS, SYSTEMS, TRIGGERS


def _demo(args: argparse.Namespace) -> int:
    from monoavoid.system.demo import DemoConfig, run_demo

    result = run_demo(DemoConfig(system=_system_config(args), seed=args.seed, out_dir=args.out,
                                 video_format=args.format))
    print(f"outcome: {result.outcome} after {result.steps} steps "
          f"(course seed {args.seed}, {args.system}, {args.depth} depth)")
    print(f"video:   {result.video}")
    print(f"plot:    {result.plot}")
    print(f"summary: {result.summary}")
    return 0


def _benchmark(args: argparse.Namespace) -> int:
    from monoavoid.system.benchmark import BenchmarkConfig, run_benchmark

    results = run_benchmark(
        BenchmarkConfig(steps=args.steps, resets=args.resets, one_core=not args.all_cores, plans=args.plans,
                        predictor_steps=args.predictor_steps),
        json_path=args.json, training=args.training, evaluation=args.evaluation,
    )
    print(json.dumps(results, indent=2))
    return 0


def _collect_depth(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from monoavoid.perception.collection import CollectConfig
    from monoavoid.system.collect_depth import collect_depth_parallel
    from monoavoid.system.workers import check_backend

    config = CollectConfig(frames=args.frames, seed=args.seed, out_dir=args.out, course=args.course)
    check_backend(args.backend, args.address)
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    with tqdm(total=config.frames, unit="frame", desc="collect-depth") as bar:
        def progress(done: int, total: int) -> None:
            bar.n = done
            bar.refresh()

        manifest = collect_depth_parallel(config, args.workers, args.backend, args.address, progress)
    print(f"{manifest['frames']} frames from {manifest['next_course']} courses in {args.out}")
    return 0


def _train_depth(args: argparse.Namespace) -> int:
    from monoavoid.perception.training import TrainDepthConfig, train_depth

    config = TrainDepthConfig(data_dir=args.data[0], more_data_dirs=tuple(args.data[1:]), out_dir=args.out,
                              init_weights=args.init, epochs=args.epochs, batch_size=args.batch_size,
                              learning_rate=args.lr, patience=args.patience, frames_in=args.frames_in,
                              seed=args.seed, threads=args.threads, bf16=not args.fp32)
    summary = train_depth(config, progress=print)
    print(json.dumps({k: summary[k] for k in ("best_epoch", "best_val_metrics", "wall_clock_s")}, indent=2))
    print(f"best weights: {args.out}/best.safetensors")
    return 0


def _eval_depth(args: argparse.Namespace) -> int:
    from monoavoid.perception.evaluation import EvalDepthConfig, evaluate_depth

    result = evaluate_depth(EvalDepthConfig(frames=args.frames, seed=args.seed, weights=args.weights,
                                            precision=args.precision, course=args.course), args.json)
    keys = ("mae", "mse", "rmsle", "huber", "mae_m", "abs_rel", "delta_1.25", "mae_m_near", "abs_rel_near",
            "delta_1.25_near")
    print("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    print("| " + " | ".join(f"{result[k]:.4g}" + (f" +- {result[k + '_se']:.2g}" if k + "_se" in result else "")
                            for k in keys if k in result) + " |")
    return 0


def _export_depth(args: argparse.Namespace) -> int:
    from monoavoid.perception.training import export_depth_weights

    print(export_depth_weights(args.run, args.dest, args.eval_json))
    return 0


def _depth_figure(args: argparse.Namespace) -> int:
    from monoavoid.figures import check_figure_path
    from monoavoid.perception.evaluation import depth_figure

    check_figure_path(args.out)
    print(depth_figure(args.out, seed=args.seed, frames=args.frames, weights=args.weights))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from monoavoid.system.evaluation import EvaluateConfig, evaluate, markdown_table

    config = EvaluateConfig(system=_system_config(args), episodes=args.episodes, seed=args.seed, workers=args.workers,
                            csv_path=args.csv, backend=args.backend, address=args.address, reuse=tuple(args.reuse))
    with tqdm(total=args.episodes, unit="episode", desc=f"evaluate {args.system}") as bar:
        def progress(done: int, total: int) -> None:
            bar.n = done
            bar.refresh()

        summary = evaluate(config, args.json, progress)
    print(markdown_table(summary))
    if args.json:
        print(f"summary: {args.json}")
    return 0


def _evaluate_suite(args: argparse.Namespace) -> int:
    from monoavoid.system.suite import SuiteConfig, evaluate_suite

    if args.course != "paper":
        raise ValueError(f"--course {args.course} is not used by evaluate-suite: pass --courses NAME ... (the first "
                         "is the reference)")
    config = SuiteConfig(system=_system_config(args), episodes=args.episodes, seed=args.seed, workers=args.workers,
                         out_dir=args.out, courses=tuple(args.courses), backend=args.backend, address=args.address,
                         reuse=tuple(args.reuse))
    result = evaluate_suite(config, progress=print)
    print(result["table"])
    print(f"plot: {result['plot']}")
    return 0


def _suite_table(args: argparse.Namespace) -> int:
    from monoavoid.system.suite import SuiteRun, compare_suites

    runs = [SuiteRun.parse(text) for text in args.runs]
    for run in runs:
        if not any(Path(run.out_dir).glob(f"{run.system}_*.csv")):
            raise ValueError(f"no {run.system}_*.csv in {run.out_dir}: is it an evaluate-suite --out of {run.system}?")
    table = compare_suites(runs, tuple(args.courses), tuple(args.versus) if args.versus else None)
    if args.out:
        from monoavoid.weights_io import atomic_write_text

        atomic_write_text(Path(args.out), table)
    print(table)
    return 0


def _plot_episodes(args: argparse.Namespace) -> int:
    from monoavoid.figures import check_figure_path
    from monoavoid.sim.courses import load_course
    from monoavoid.system.evaluation import record_episodes
    from monoavoid.system.plots import plot_controlled_episodes

    check_figure_path(args.out)
    episodes = record_episodes(_system_config(args), args.seeds)
    title = (f"{args.system}" + (f" ({args.expert} expert)" if args.system == "expert-only" else "")
             + f", {args.depth} depth")
    print(plot_controlled_episodes(episodes, load_course(args.course).course, args.out, title))
    return 0


def _train_policy(args: argparse.Namespace) -> int:
    from monoavoid.policy.agent import RainbowConfig
    from monoavoid.policy.training import TrainPolicyConfig, train_policy

    if args.lr is not None and not args.lr > 0:
        raise ValueError(f"--lr must be > 0 (e.g. 1e-4), got {args.lr}")
    if not 0 <= args.ema < 1:
        raise ValueError(f"--ema must be in [0, 1) (0: no averaged copy), got {args.ema}")
    if args.n_step < 1:
        raise ValueError(f"--n-step must be >= 1 (1: one-step targets; the paper's Rainbow: 3), got {args.n_step}")
    if args.replay_capacity < TrainPolicyConfig.learning_starts:
        raise ValueError(f"--replay-capacity must be >= {TrainPolicyConfig.learning_starts} transitions (learning "
                         f"starts once the buffer holds that many; default {TrainPolicyConfig.replay_capacity}), "
                         f"got {args.replay_capacity}")
    rainbow = RainbowConfig(ema_decay=args.ema, n_step=args.n_step,
                            **({} if args.lr is None else {"learning_rate": args.lr}))

    config = TrainPolicyConfig(depth=args.depth, penalty_schedule=args.penalty_schedule, out_dir=args.out,
                               envs=args.envs, seed=args.seed, eval_every=args.eval_every,
                               eval_episodes=args.eval_episodes, replay_capacity=args.replay_capacity,
                               max_steps=args.steps, init_weights=args.init_weights,
                               rainbow=rainbow, course=args.course, inputs=args.inputs,
                               history=args.history, depth_weights=args.depth_weights)
    summary = train_policy(config, progress=print)
    print(json.dumps({k: summary[k] for k in ("env_steps", "updates", "episodes", "wall_s", "first_80_steps")},
                     indent=2))
    return 0


def _collect_collision(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from monoavoid.system.collect_collision import CollectCollisionConfig, collect_collision
    from monoavoid.system.systems import SystemConfig

    pilot = SystemConfig(system=args.system).nominal if args.system else (args.pilot or "rl")
    if args.system and args.pilot and args.pilot != pilot:
        raise ValueError(f"--pilot {args.pilot} with --system {args.system}: that hybrid's pilot is {pilot}; leave "
                         "--pilot out")
    config = CollectCollisionConfig(pilot=pilot, episodes=args.episodes, seed=args.seed,
                                    out_dir=args.out or f"data/collision_{pilot}",
                                    depth=args.depth, workers=args.workers, policy_weights=args.policy_weights,
                                    depth_weights=args.depth_weights, course=args.course, backend=args.backend,
                                    address=args.address, hybrid=args.system, collision_weights=args.collision_weights,
                                    counterfactual=args.counterfactual, label_every=args.label_every,
                                    explore=args.explore, **_hybrid_options(args))
    with tqdm(unit="shard", desc="collect-collision") as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.n = done
            bar.refresh()

        sizes = collect_collision(config, progress)
    print(json.dumps(sizes))
    return 0


def _history(text: str) -> tuple[int, ...]:
    """"10,20" -> (10, 20); "" or "none" -> () (the paper's single-frame network)."""
    if text.strip().lower() in ("", "none"):
        return ()
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected steps before the current frame, comma-separated (e.g. 10,20) "
                                         f"or 'none', got {text!r}") from None


def _train_collision(args: argparse.Namespace) -> int:
    from monoavoid.safety.training import TrainCollisionConfig, export_collision_weights, train_collision

    if args.alarm_at is not None and not (args.export and 0 < args.alarm_at < 1 and args.members == 1):
        raise ValueError(f"--alarm-at T folds a threshold in (0, 1) into one exported network: give --export PATH "
                         f"too, with --members 1 (got --alarm-at {args.alarm_at}, --export {args.export}, --members "
                         f"{args.members}); refused before any training")
    config = TrainCollisionConfig(data=tuple(args.data), train_only=tuple(args.train_only or ()), out_dir=args.out,
                                  batches=args.batches, lr=args.lr, seed=args.seed, eval_every=args.eval_every,
                                  history=args.history, select_by=args.select_by, batch_size=args.batch_size,
                                  members=args.members, ema=args.ema, labels=args.labels,
                                  counterfactual=args.counterfactual, inputs=args.inputs)
    summary = train_collision(config, progress=print)
    print(json.dumps({k: summary[k] for k in ("data", "best_score", "best_batches", "wall_s")}, indent=2))
    if args.export:
        print(f"exported {export_collision_weights(args.out, args.export, alarm_at=args.alarm_at)}")
    return 0


def _trained_on_labels(weights: str) -> str:
    """What a predictor learned to warn of (its sidecar's `config.labels`; older ones: collisions)."""
    from monoavoid.registry import weights_path
    from monoavoid.weights_io import load_tensors

    _, sidecar = load_tensors(weights_path(weights), "monoavoid train-collision")
    return str(sidecar.get("config", {}).get("labels") or "collision")


def _eval_collision(args: argparse.Namespace) -> int:
    from monoavoid.registry import default_predictor
    from monoavoid.safety.data import load_collision_data
    from monoavoid.safety.evaluation import collision_figure, evaluate_collision, load_net
    from monoavoid.system.collect_collision import CollectCollisionConfig, collect_collision
    from monoavoid.weights_io import atomic_write_text

    if args.figure:
        from monoavoid.figures import check_figure_path

        check_figure_path(args.figure, "--figure")
    if not 0.0 <= args.threshold <= 1.0:
        raise ValueError(f"--threshold must lie in [0, 1], got {args.threshold}")
    course = "" if args.course == "paper" else f"{Path(args.course).stem}_"  # the paper's: the folder name of before
    data_dirs = args.data or [f"out/collision_eval_{args.pilot}_{course}{args.seed}"]
    # The default folder always goes through the collector, which resumes it and refuses one collected with other
    # settings (it was reused whatever --course or --episodes said); a folder of one's own is read as it is.
    collecting = args.data is None or (len(data_dirs) == 1 and not any(Path(data_dirs[0]).glob("shard_*.npz")))
    if args.depth_weights and not collecting:
        raise ValueError(f"--depth-weights sets the CNN new episodes are collected through; {', '.join(data_dirs)} "
                         "hold(s) collected ones, read as they are: leave it out, or pass an empty --data folder")
    if collecting:
        collect_collision(CollectCollisionConfig(pilot=args.pilot, episodes=args.episodes, seed=args.seed,
                                                 out_dir=data_dirs[0], workers=args.workers, course=args.course,
                                                 policy_weights=args.policy_weights,
                                                 depth_weights=args.depth_weights))
    weights = args.weights or default_predictor(args.pilot, policy_weights=args.policy_weights)
    labels = args.labels or _trained_on_labels(weights)
    figures, _ = evaluate_collision(load_net(weights), load_collision_data(*data_dirs, labels=labels), seed=args.seed,
                                    batches=args.batches, threshold=args.threshold)
    figures.update(weights=str(weights), data_dir=", ".join(map(str, data_dirs)), seed=args.seed, labels=labels)
    if args.json:
        atomic_write_text(Path(args.json), json.dumps(figures, indent=2))
    if args.figure:
        print(collision_figure(figures, args.figure,
                               f"collision predictor ({args.pilot} pilot), fresh seeds {args.seed}+"))
    keys = ("accuracy", "precision", "recall", "f1", "cross_entropy", "tpr", "tnr", "fpr", "fnr")
    print("paper protocol: " + ", ".join(f"{k} {figures[k]:.3f}" for k in keys))
    interval = figures["interval"]
    print(f"95 % over the {interval['episodes']} episodes (episode bootstrap): " + ", ".join(
        f"{k} {interval[k + '_95'][0]:.3f}-{interval[k + '_95'][1]:.3f}" for k in ("precision", "recall", "f1")))
    natural = figures["natural"]
    print("natural balance: " + ", ".join(f"{k} {natural[k]:.3f}" for k in ("precision", "recall", "f1", "auroc",
                                                                            "average_precision"))
          + f"; false alarms per episode {figures['alarms']['false_alarms_per_episode']:.3f}")
    return 0


def _read_json(path: str, flag: str) -> dict:
    if not Path(path).is_file():
        raise ValueError(f"{flag} {path}: no such file")
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{flag} {path}: not JSON ({error})") from None


def _export_policy(args: argparse.Namespace) -> int:
    from monoavoid.policy.training import export_policy, export_snapshot
    from monoavoid.system.select_policy import ship_verdict

    evaluation = _read_json(args.eval_json, "--eval-json") if args.eval_json else None
    if evaluation is not None:
        # the written rule, said aloud; exporting elsewhere than the shipped place stays the user's choice
        print("ship rule (docs/policy.md, Selection): " + ship_verdict(evaluation)[1])
    if args.snapshot:
        selection = _read_json(args.selection, "--selection") if args.selection else None
        print(export_snapshot(args.snapshot, args.dest, selection, evaluation))
    else:
        print(export_policy(args.run, args.stage, args.dest, evaluation))
    return 0


def _select_policy(args: argparse.Namespace) -> int:
    from monoavoid.system.select_policy import SelectPolicyConfig, select_policy

    config = SelectPolicyConfig(runs=tuple(args.runs), courses=tuple(args.courses), episodes=args.episodes,
                                seed=args.seed, top=args.top, depth_weights=args.depth_weights, out_dir=args.out,
                                workers=args.workers, backend=args.backend, address=args.address,
                                extra=tuple(args.extra))
    result = select_policy(config)
    print((Path(args.out) / "selection.md").read_text())
    print(f"chosen: {result['chosen']}")
    return 0


def _learning_curve(args: argparse.Namespace) -> int:
    from monoavoid.figures import check_figure_path
    from monoavoid.policy.learning_curve import plot_learning_curve, stage_starts
    from monoavoid.weights_io import load_tensors

    check_figure_path(args.out)
    runs, stages, folders = {}, {}, {}
    for item in args.weights:
        label, _, path = item.rpartition("=")
        if Path(path).is_dir():  # a train-policy --out folder, finished or still running
            _, meta = load_tensors(Path(path) / "checkpoint.safetensors", f"monoavoid train-policy --out {path}")
            label = label or Path(path).name
            runs[label] = meta["state"]["evaluations"]
            schedule = meta.get("config", {}).get("penalty_schedule")
            if schedule:
                stages[label] = stage_starts(schedule)
            folders[Path(path).resolve()] = label
        else:
            _, sidecar = load_tensors(path, "monoavoid export-policy")
            runs[label or Path(path).stem] = sidecar["training_evaluations"]
    validation = json.loads(Path(args.selection).read_text())["candidates"] if args.selection else None
    for row in validation or []:  # a candidate's star in its run's colour (snapshots live in RUN/snapshots/)
        row["run"] = folders.get(Path(row["weights"]).resolve().parent.parent)
    print(plot_learning_curve(runs, args.out, validation, stages))
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from monoavoid.system.reproduce import PARTS, ReproduceConfig, reproduce

    weights = {}
    for item in args.weights or []:
        name, sep, path = item.partition("=")
        if not sep:
            raise ValueError("--weights entries are NAME=PATH (e.g. policy=runs/policy/best_stage2.safetensors), "
                             f"got {item!r}")
        weights[name] = path
    config = ReproduceConfig(episodes=args.episodes, other_episodes=args.other_episodes,
                             sweep_episodes=args.sweep_episodes, sweep_thresholds=tuple(args.sweep_thresholds),
                             seed=args.seed, workers=args.workers, out_dir=args.out, retrain=args.retrain,
                             parts=tuple(args.parts or PARTS), collision_episodes=args.collision_episodes,
                             weights=weights)
    print(f"report: {reproduce(config)}")
    return 0


# ----------------------------------------------------------------------------------------------- shared flags
def _add_depth_flags(parser: argparse.ArgumentParser) -> None:
    """--depth and --depth-weights, defined once: every command that flies reads the same depth by default."""
    parser.add_argument("--depth", choices=list(DEPTHS), default="estimated",
                        help="depth map every part reads: the depth CNN's estimate (the paper's system; default) "
                             "or the true one")
    parser.add_argument("--depth-weights", help="depth CNN weights, a registered name or a path (default: the "
                                                "one the RL pilot was trained on; expert-only: depth_mix; "
                                                "else depth)")


def _add_course_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--course", default="paper",
                        help="course flown: a shipped name (paper, dense, narrow, long, obstacles, clutter, moving, "
                             "noisy-odometry, overcast, dusk, fog; mix for training) or a .toml course file "
                             "(docs/courses.md); default: paper")


def _add_workers_flags(parser: argparse.ArgumentParser) -> None:
    """--workers and where they run (--backend, --address): evaluate, evaluate-suite, collect-collision."""
    parser.add_argument("--workers", type=int, default=2, help="parallel workers (processes or Ray actors)")
    parser.add_argument("--backend", choices=["local", "ray"], default="local",
                        help="local: spawned processes on this machine; ray: Ray actors (pip install "
                             "'monoavoid[ray]'; docs/ray.md)")
    parser.add_argument("--address", default=None,
                        help="--backend ray: the Ray cluster to join (e.g. 10.0.0.1:6379, or 'auto'); "
                             "default: start a local Ray")


def _add_system_flags(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """The flags of a system (SystemConfig), defined once for demo, evaluate and plot-episodes."""
    parser.add_argument("--system", required=default is None, default=default, choices=list(SYSTEMS),
                        help="hybrid-expert (the paper's system), hybrid-astar, rl, expert-only, straight, "
                             "astar-only, dodge")
    _add_course_flag(parser)
    _add_depth_flags(parser)
    _add_hybrid_flags(parser)
    parser.add_argument("--trigger", choices=list(TRIGGERS), default="learned",
                        help="what starts the contingency: the collision predictor or the geometric corridor stand-in")
    parser.add_argument("--trigger-range", type=float, default=8.0,
                        help="--trigger corridor: obstacle in the drone's corridor nearer than this (m)")
    parser.add_argument("--policy-weights",
                        help="Rainbow weights for rl and the hybrids (name or path; default: shipped)")
    parser.add_argument("--collision-weights", help="collision predictor weights (name or path; default: the one "
                                                    "trained beside the nominal pilot, named by its sidecar)")
    parser.add_argument("--shield", choices=list(SHIELDS), default=None,
                        help="systems with a learned predictor: at an alarm, fly the paper action it rates safest "
                             "for one step if that does not alarm, else hand over (first; steer: the same among "
                             "left, forward and right), or fly it always, handing over only where no rating is "
                             "finite (only), or off; default: first for hybrid-expert with --trigger learned, off "
                             "otherwise")


def _expert_spec(spec: str) -> str:
    try:
        return canonical_expert(spec)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _add_hybrid_flags(parser: argparse.ArgumentParser) -> None:
    """How a hybrid flies (`systems.HYBRID_OPTIONS`): for the systems, and for the safety layer's data and rounds,
    which must fly the hybrid they guard."""
    parser.add_argument("--expert", type=_expert_spec, default="remembering", metavar="{" + ",".join(EXPERTS) + "}",
                        help="contingency expert: Algorithm 1 as written (paper), corridor-clearing (improved), or "
                             "that and never sidestepping into an obstacle it saw earlier beside it (remembering); "
                             "the last two take changes after '+' (e.g. remembering+replan; "
                             "docs/contingency.md)")
    parser.add_argument("--astar", choices=list(ASTARS), default="paper",
                        help="A* contingency: Procedures A-D on the current frame (paper) or with the squares of "
                             "earlier frames kept by dead reckoning (improved)")
    parser.add_argument("--astar-backups", type=int, default=0, metavar="N",
                        help="A*: when no path is found, back up 1 m and plan again up to N times before the "
                             "appendix's turns (default 0: the appendix's rules)")
    parser.add_argument("--threshold", type=float, default=0.5, help="P(collision) that starts the contingency")
    parser.add_argument("--handback-cap", type=int, default=None, metavar="N",
                        help="hybrids: after N hand-backs in a row that the predictor alarmed on, let the nominal "
                             "pilot fly 10 steps unchecked (default: uncapped)")


def _hybrid_options(args: argparse.Namespace) -> dict:
    return {"expert": args.expert, "astar": args.astar, "astar_backups": args.astar_backups,
            "threshold": args.threshold, "handback_cap": args.handback_cap}


def _system_config(args: argparse.Namespace):
    from monoavoid.system.systems import SystemConfig, ignored_settings

    config = SystemConfig(system=args.system, depth=args.depth, trigger=args.trigger,
                          trigger_range_m=args.trigger_range, depth_weights=args.depth_weights,
                          policy_weights=args.policy_weights, collision_weights=args.collision_weights,
                          course=args.course, shield=args.shield, **_hybrid_options(args))
    ignored = ignored_settings(config)
    if ignored:  # refused here; the Python API warns (`make_system`)
        raise ValueError(ignored[0])
    return config


# ----------------------------------------------------------------------------------------------- one per command
def _add_demo(sub) -> None:
    demo = sub.add_parser("demo", help="fly one course; write a video, a top-down plot and a summary")
    _add_system_flags(demo, default="hybrid-expert")
    demo.add_argument("--seed", type=int, default=0, help="course seed (default 0)")
    demo.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    demo.add_argument("--format", choices=["mp4", "gif"], default="mp4", help="video format")
    demo.set_defaults(func=_demo)


def _add_evaluate(sub) -> None:
    evaluation = sub.add_parser("evaluate", help="fly a system on N paired courses; CSV + JSON + Markdown table")
    _add_system_flags(evaluation)
    evaluation.add_argument("--episodes", type=int, default=100)
    evaluation.add_argument("--seed", type=int, default=0, help="episode i flies course seed S + i")
    _add_workers_flags(evaluation)
    evaluation.add_argument("--json", help="summary JSON (the per-episode CSV goes beside it unless --csv)")
    evaluation.add_argument("--csv", help="per-episode CSV; rerunning with the same path resumes")
    evaluation.add_argument("--reuse", nargs="+", default=[], metavar="CSV",
                            help="per-episode CSVs of other evaluations: their episodes with no hand-over are taken, "
                                 "not flown (the same flights: the same nominal pilot, depth, course and, for a "
                                 "guarded system, trigger; refused otherwise; docs/hybrid.md)")
    evaluation.set_defaults(func=_evaluate)


def _sweep(args: argparse.Namespace) -> int:
    from monoavoid.system.sweep import SweepConfig, run_sweep

    config = SweepConfig(command=args.train_command, seeds=tuple(args.seeds), grid=tuple(args.grid),
                         args=tuple(args.args),
                         out_dir=args.out, workers=args.workers, backend=args.backend, address=args.address)
    report = run_sweep(config, progress=print)
    failed = [name for name, trial in report["trials"].items() if trial.get("returncode") != 0]
    print(f"{len(report['trials']) - len(failed)} of {len(report['trials'])} trials finished; {args.out}/sweep.json")
    if failed:
        print(f"failed: {', '.join(failed)} (see sweep.json; rerun the same command to resume them)", file=sys.stderr)
    return 1 if failed else 0


def _add_sweep(sub) -> None:
    sweep = sub.add_parser("sweep", help="seeds x a grid of flag values of train-policy or train-collision, one trial "
                                         "per worker (local or Ray); each trial resumes from its --out",
                           usage="monoavoid sweep {train-policy,train-collision} [--seeds S ...] [--grid FLAG=V1,V2] "
                                 "[--out DIR] [--workers W] [--backend local|ray] [--address A] -- COMMAND ARGS")
    sweep.add_argument("train_command", choices=["train-policy", "train-collision"])
    sweep.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    sweep.add_argument("--grid", action="append", default=[], metavar="FLAG=V1,V2",
                       help="a flag of the command (without its dashes) and its values, e.g. lr=1e-3,3e-4; repeat "
                            "for a grid (every combination)")
    sweep.add_argument("--out", default="runs/sweep", help="one folder per trial under it, and sweep.json")
    _add_workers_flags(sweep)
    # After "--": the command's own arguments, the same for every trial (main splits them off before parsing).
    sweep.set_defaults(func=_sweep, args=[])


def _train_safety(args: argparse.Namespace) -> int:
    from monoavoid.system.safety_rounds import SafetyRoundsConfig, train_safety

    config = SafetyRoundsConfig(system=args.system, rounds=args.rounds, episodes=args.episodes,
                                val_episodes=args.val_episodes, open_loop_data=tuple(args.open_loop_data),
                                initial_weights=args.initial_weights, policy_weights=args.policy_weights,
                                depth=args.depth, depth_weights=args.depth_weights, course=args.course,
                                counterfactual=not args.observed_only, label_every=args.label_every,
                                history=args.history, ema=args.ema, inputs=args.inputs, batches=args.batches,
                                select_by=args.select_by, out_dir=args.out,
                                workers=args.workers, backend=args.backend, address=args.address,
                                **_hybrid_options(args))
    report = train_safety(config, progress=print)
    for entry in report["rounds"]:
        v = entry["validation"]
        print(f"round {entry['round']}: completion {v['completion_rate']:.3f}, collision {v['collision_rate']:.3f}, "
              f"out of bounds {v['out_of_bounds_rate']:.3f}  ({entry['weights']})")
    print(f"chosen: round {report['chosen_round']} ({report['choice_rule']}); {args.out}/rounds.json")
    return 0


def _add_label_every_flag(parser) -> None:
    parser.add_argument("--label-every", type=int, default=1, metavar="K",
                        help="counterfactual labels on every K-th contingency-flown step of an activation only (the "
                             "first always; the others are left out of training; default 1: all)")


def _add_predictor_inputs_flag(parser) -> None:
    parser.add_argument("--inputs", choices=["paper", "track"], default="paper",  # features.POLICY_INPUTS
                        help="what each frame holds: the paper's 160-vector, or 'track': + the distances to the "
                             "track's edges (data collected since the track's width is kept)")


def _add_train_safety(sub) -> None:
    safety = sub.add_parser("train-safety", help="the safety layer in rounds: fly the hybrid with the last "
                                                 "predictor, aggregate, retrain, choose by closed-loop validation")
    safety.add_argument("--system", choices=["hybrid-expert", "hybrid-astar", "expert-only"], default="hybrid-expert")
    safety.add_argument("--rounds", type=int, default=2)
    safety.add_argument("--episodes", type=int, default=1000, help="hybrid flights collected per round")
    safety.add_argument("--val-episodes", type=int, default=200, help="closed-loop validation courses per round "
                                                                      "(seeds 7,000,000+)")
    safety.add_argument("--open-loop-data", nargs="+", default=["data/collision_rl"],
                        help="round 0's data: collect-collision folders of the pilot flying alone")
    safety.add_argument("--initial-weights", help="round 0's predictor (default: the one trained beside the pilot)")
    safety.add_argument("--policy-weights", help="the nominal RL pilot the hybrid guards (name or path; default: "
                                                 "shipped); the rounds fly it")
    _add_depth_flags(safety)
    safety.add_argument("--batches", type=int, default=20_000, help="training batches per round")
    safety.add_argument("--select-by", choices=["protocol_f1", "average_precision"], default="protocol_f1",
                        help="open-loop figure that keeps each round's checkpoint (the rounds are chosen among in "
                             "closed loop)")
    safety.add_argument("--observed-only", action="store_true",
                        help="no counterfactual labels: observed outcomes only (DAgger-style)")
    _add_label_every_flag(safety)
    safety.add_argument("--history", default="none", type=_history,
                        help="the predictor's earlier frames, in steps back (e.g. 10,20); 'none': the paper's one")
    safety.add_argument("--ema", type=float, default=0.0,
                        help="keep and validate a moving average of the weights with this decay per batch (0: off)")
    _add_predictor_inputs_flag(safety)
    safety.add_argument("--out", default="runs/safety")
    _add_course_flag(safety)
    _add_hybrid_flags(safety)
    _add_workers_flags(safety)
    safety.set_defaults(func=_train_safety)


def _add_evaluate_suite(sub) -> None:
    from monoavoid.sim.courses import SUITE
    from monoavoid.system.suite import SUITE_SEED

    suite = sub.add_parser("evaluate-suite", help="fly a system on every course of the distribution-shift suite "
                                                  "(paired seeds); per-course CSV + JSON, a table and a plot")
    _add_system_flags(suite)
    suite.add_argument("--episodes", type=int, default=200, help="courses per suite course")
    suite.add_argument("--seed", type=int, default=SUITE_SEED, help="episode i flies course seed S + i on every course")
    _add_workers_flags(suite)
    suite.add_argument("--out", default="out/suite",
                       help="output folder (SYSTEM_COURSE.csv/.json, SYSTEM_suite.md/.png)")
    suite.add_argument("--courses", nargs="+", default=list(SUITE),
                       help="course names or .toml files; the first is the reference (default: the shipped suite)")
    suite.add_argument("--reuse", nargs="+", default=[], metavar="[DIR:]SYSTEM",
                       help="other systems' evaluate-suite outputs (in --out, or DIR): per course, their episodes "
                            "with no hand-over are taken, not flown (as evaluate --reuse)")
    suite.set_defaults(func=_evaluate_suite)

    table = sub.add_parser("suite-table", help="one table of several systems' evaluate-suite outputs, per course, "
                                               "with a paired comparison of two of them")
    table.add_argument("runs", nargs="+", help="[LABEL=]DIR:SYSTEM, e.g. out/suite:hybrid-expert")
    table.add_argument("--courses", nargs="+", default=list(SUITE))
    table.add_argument("--versus", nargs=2, metavar=("A", "B"),
                       help="labels of two runs: the paired change A - B of completion on the same seeds")
    table.add_argument("--out", help="write the Markdown table here too")
    table.set_defaults(func=_suite_table)


def _add_plot_episodes(sub) -> None:
    plot = sub.add_parser("plot-episodes", help="top-down plots: who flew where, A* squares and paths")
    _add_system_flags(plot)
    plot.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    plot.add_argument("--out", default="out/episodes.png")
    plot.set_defaults(func=_plot_episodes)


def _add_benchmark(sub) -> None:
    bench = sub.add_parser("benchmark", help="environment speed and memory figures")
    bench.add_argument("--json", help="write the figures to this JSON file")
    bench.add_argument("--steps", type=int, default=300, help="env steps to time")
    bench.add_argument("--resets", type=int, default=300, help="resets to time and to measure memory over")
    bench.add_argument("--plans", type=int, default=200, help="A* planning calls to time")
    bench.add_argument("--predictor-steps", type=int, default=500, help="collision-predictor steps to time per repeat")
    bench.add_argument("--all-cores", action="store_true", help="do not pin to one core")
    bench.add_argument("--training", action="store_true",
                       help="also Rainbow training throughput, true and estimated depth (~3 min)")
    bench.add_argument("--evaluation", action="store_true",
                       help="also hybrid-expert evaluation time per 1000 episodes (~2 min)")
    bench.set_defaults(func=_benchmark)


def _add_depth_commands(sub) -> None:
    collect = sub.add_parser("collect-depth", help="collect (image, 9x16 true depth) pairs; resumes")
    collect.add_argument("--frames", type=int, default=14048, help="frames to store (paper: 14,048)")
    collect.add_argument("--seed", type=int, default=0, help="first course seed")
    collect.add_argument("--out", default="data/depth", help="output folder (shards + manifest.json)")
    _add_course_flag(collect)
    _add_workers_flags(collect)
    collect.set_defaults(func=_collect_depth)

    train = sub.add_parser("train-depth", help="train the depth CNN (resumes from --out/checkpoint.safetensors)")
    train.add_argument("--data", nargs="+", default=["data/depth"],
                       help="folder(s) written by collect-depth, trained on together")
    train.add_argument("--init", default=None, help="start from these depth weights (fine-tune), e.g. "
                       "src/monoavoid/weights/depth.safetensors")
    train.add_argument("--out", default="runs/depth", help="run folder: checkpoints, best.safetensors, tensorboard/")
    train.add_argument("--epochs", type=int, default=30)
    train.add_argument("--batch-size", type=int, default=32)
    train.add_argument("--lr", type=float, default=1e-3)
    train.add_argument("--patience", type=int, default=5, help="early stopping on validation Huber loss")
    train.add_argument("--frames-in", type=int, default=1, help="consecutive frames stacked (paper's b)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--threads", type=int, default=2)
    train.add_argument("--fp32", action="store_true", help="no bf16 autocast")
    train.set_defaults(func=_train_depth)

    evaluate = sub.add_parser("eval-depth", help="depth metrics on fresh courses (paper's Table 2 and metres)")
    evaluate.add_argument("--frames", type=int, default=1405)
    evaluate.add_argument("--seed", type=int, default=1_000_000, help="first course seed (never used in training)")
    evaluate.add_argument("--weights", help="weights, a registered name or a path (default: depth)")
    evaluate.add_argument("--precision", choices=["auto", "bf16", "fp32"], default="auto")
    evaluate.add_argument("--json", help="write the metrics here")
    _add_course_flag(evaluate)
    evaluate.set_defaults(func=_eval_depth)

    export = sub.add_parser("export-depth", help="copy a run's best depth weights (+ sidecar) to the shipped place")
    export.add_argument("--run", default="runs/depth")
    export.add_argument("--dest", default="src/monoavoid/weights/depth.safetensors")
    export.add_argument("--eval-json", help="eval-depth JSON to record in the sidecar")
    export.set_defaults(func=_export_depth)

    figure = sub.add_parser("depth-figure", help="the paper's Figure 2 on fresh frames")
    figure.add_argument("--out", default="out/depth_figure.png")
    figure.add_argument("--seed", type=int, default=2_000_000)
    figure.add_argument("--frames", type=int, default=4)
    figure.add_argument("--weights", help="weights, a registered name or a path (default: depth)")
    figure.set_defaults(func=_depth_figure)


def _add_policy_commands(sub) -> None:
    policy = sub.add_parser("train-policy", help="Rainbow DQN with the lambda curriculum (resumes from --out)")
    policy.add_argument("--depth", choices=list(DEPTHS), default="estimated",
                        help="depth the policy learns from: the depth CNN's estimate (default) or the true map")
    policy.add_argument("--penalty-schedule", default="20:200000",
                        help="LAMBDA:STEPS,... e.g. 20:300000,30:100000,40:100000")
    policy.add_argument("--out", default="runs/policy")
    policy.add_argument("--envs", type=int, default=2, help="env worker processes")
    policy.add_argument("--seed", type=int, default=0)
    policy.add_argument("--steps", type=int,
                        help="stop after this many env steps in all (rerun to resume); default: the schedule")
    policy.add_argument("--eval-every", type=int, default=10_000)
    policy.add_argument("--eval-episodes", type=int, default=20)
    policy.add_argument("--init-weights", help="start from these policy weights (fine-tune, e.g. a shipped policy) "
                                               "instead of from scratch")
    policy.add_argument("--lr", type=float,
                        help="Adam learning rate (default: RainbowConfig's 5e-4; lower for a fine-tune)")
    policy.add_argument("--inputs", choices=["paper", "track"], default="paper",  # features.POLICY_INPUTS
                        help="what the network reads: the paper's 160-vector, or 'track': + the distances to the "
                             "track's edges (for courses of varying width, e.g. --course mix)")
    policy.add_argument("--ema", type=float, default=0.9995,  # RainbowConfig.ema_decay
                        help="decay per update of the averaged copy of the network kept beside it (snapshots/"
                             "ema_*); 0: none")
    policy.add_argument("--depth-weights",
                        help="depth CNN for --depth estimated (name or path; default: the shipped one)")
    # the defaults are RainbowConfig's and TrainPolicyConfig's (written here: the parser does not import torch;
    # test_policy_training checks that they agree)
    policy.add_argument("--n-step", type=int, default=3,
                        help="steps summed in each return target before bootstrapping (default %(default)s)")
    policy.add_argument("--replay-capacity", type=int, default=200_000,
                        help="transitions the prioritised replay keeps (default %(default)s, ~1.3 kB each on disk)")
    policy.add_argument("--history", default="none", type=_history,
                        help="earlier frames to read too, in steps back (e.g. 3: 0.3 s, how far a mover has "
                             "moved); 'none': the paper's single frame")
    _add_course_flag(policy)
    policy.set_defaults(func=_train_policy)

    export_p = sub.add_parser("export-policy",
                              help="copy a stage's best Rainbow policy (+ sidecar) to the shipped place")
    export_p.add_argument("--run", default="runs/policy")
    export_p.add_argument("--stage", type=int, default=2, help="curriculum stage (0: first lambda)")
    export_p.add_argument("--dest", default="src/monoavoid/weights/policy.safetensors")
    export_p.add_argument("--eval-json", help="`evaluate` summary JSON to record in the sidecar")
    export_p.add_argument("--snapshot", help="export this kept snapshot (runs/X/snapshots/steps_* or ema_steps_*, "
                                             "e.g. the one select-policy chose) instead of a stage's best")
    export_p.add_argument("--selection", help="with --snapshot: select-policy's selection.json, for the sidecar")
    export_p.set_defaults(func=_export_policy)

    select = sub.add_parser("select-policy", help="fly the best snapshots of training runs (and their averaged "
                                                  "twins) on validation courses; choose by the written rule")
    select.add_argument("--runs", nargs="*", default=[], help="train-policy --out folders")
    select.add_argument("--extra", nargs="*", default=[], help="more policy weights files to fly beside them")
    select.add_argument("--courses", nargs="+", default=["paper", "mix"])
    select.add_argument("--episodes", type=int, default=50, help="validation courses per course")
    select.add_argument("--seed", type=int, default=5_500_000, help="first validation course seed")
    select.add_argument("--top", type=int, default=2, help="snapshots per run, by in-training evaluation")
    select.add_argument("--depth-weights", help="depth CNN to fly on (default: each candidate's training one)")
    select.add_argument("--out", default="out/select_policy")
    _add_workers_flags(select)
    select.set_defaults(func=_select_policy)

    curve = sub.add_parser("learning-curve", help="plot greedy completion vs env steps from policy sidecars")
    curve.add_argument("weights", nargs="+",
                       help="LABEL=path/to/policy.safetensors (its sidecar holds the evaluations) or "
                            "LABEL=runs/DIR (a train-policy --out folder: its checkpoint's evaluations)")
    curve.add_argument("--selection", help="select-policy's selection.json: its candidates' validation completion "
                                           "is drawn at their env steps")
    curve.add_argument("--out", default="out/learning_curve.png")
    curve.set_defaults(func=_learning_curve)


def _add_collision_commands(sub) -> None:
    collect = sub.add_parser("collect-collision",
                             help="fly a pilot alone, or a hybrid guarded by its predictor (--system); store what "
                                  "the predictor learns from")
    collect.add_argument("--pilot", choices=["rl", "straight"], default=None,
                         help="the pilot flying alone (default rl); with --system, the hybrid's own (rl, or straight "
                              "for expert-only), so leave it out")
    collect.add_argument("--episodes", type=int, default=1000)
    collect.add_argument("--seed", type=int, default=0, help="episode i flies course seed S + i")
    collect.add_argument("--out", help="default: data/collision_PILOT")
    _add_depth_flags(collect)
    _add_workers_flags(collect)
    collect.add_argument("--policy-weights", help="Rainbow weights for --pilot rl (name or path; default: shipped)")
    collect.add_argument("--system", choices=["hybrid-expert", "hybrid-astar", "expert-only"], default=None,
                         help="fly this hybrid, its predictor guarding its pilot, and store who flew and the pilot's "
                              "intended action (the safety layer's data); default: the pilot alone")
    collect.add_argument("--collision-weights", help="--system: the predictor guarding it (default: the one "
                                                     "trained beside its pilot)")
    collect.add_argument("--counterfactual", action="store_true",
                         help="--system: also label the steps a hand-over censors by flying the pilot from a "
                              "snapshot of the simulator")
    collect.add_argument("--explore", type=float, default=0.0, metavar="P",
                         help="the pilot alone: fly a uniformly random paper action on a fraction P of the steps, so "
                              "the data shows what the other actions lead to (default 0: the pilot's own)")
    _add_label_every_flag(collect)
    _add_course_flag(collect)
    _add_hybrid_flags(collect)
    collect.set_defaults(func=_collect_collision)

    train_c = sub.add_parser("train-collision", help="train the collision predictor (25 %% positive batches; resumes)")
    train_c.add_argument("--data", nargs="+", default=["data/collision_rl"],
                         help="one or more collect-collision folders")
    train_c.add_argument("--train-only", nargs="+",
                         help="extra folders used for training only (validation comes from --data)")
    train_c.add_argument("--out", default="runs/collision_rl")
    train_c.add_argument("--batches", type=int, default=20_000)
    train_c.add_argument("--lr", type=float, default=1e-3)
    train_c.add_argument("--seed", type=int, default=0)
    train_c.add_argument("--eval-every", type=int, default=1_000)
    train_c.add_argument("--select-by", choices=["protocol_f1", "average_precision"], default="protocol_f1",
                         help="validation figure that keeps the best checkpoint")
    train_c.add_argument("--history", default="none", type=_history,
                         help="earlier frames to read too, in steps back (e.g. 10,20); "
                              "'none': the paper's single-frame net")
    train_c.add_argument("--batch-size", type=int, default=64, help="frames per batch (25 %% of them positive)")
    train_c.add_argument("--members", type=int, default=1,
                         help="train an ensemble of this many networks (seeds SEED, SEED+1, ...; one validation split) "
                              "whose probabilities are averaged; 1: a single network")
    train_c.add_argument("--ema", type=float, default=0.0,
                         help="validate and keep a moving average of the weights with this decay per batch "
                              "(e.g. 0.999); 0: the trained weights themselves")
    train_c.add_argument("--labels", choices=["collision", "failure"], default="collision",
                         help="what a positive step warns of: a collision within the horizon (the paper's), or "
                              "any failure (a collision or out of bounds)")
    _add_predictor_inputs_flag(train_c)
    train_c.add_argument("--counterfactual", action="store_true",
                         help="label the steps a hand-over censored by the stored counterfactual flights")
    train_c.add_argument("--export", help="also copy the best weights (+ sidecar) here, "
                                          "e.g. src/monoavoid/weights/collision_rl.safetensors")
    train_c.add_argument("--alarm-at", type=float, metavar="T",
                         help="--export: fold threshold T (chosen in closed loop) into the exported network, so that "
                              "its P(collision) crosses 0.5 where the trained one crossed T")
    train_c.set_defaults(func=_train_collision)

    eval_c = sub.add_parser("eval-collision",
                            help="predictor figures on fresh-seed episodes (paper protocol + natural balance)")
    eval_c.add_argument("--pilot", choices=["rl", "straight"], default="rl")
    eval_c.add_argument("--seed", type=int, default=3_000_000,
                        help="fresh course seeds S..S+episodes-1, and the batch sampling seed")
    eval_c.add_argument("--episodes", type=int, default=200)
    eval_c.add_argument("--data", nargs="+", help="collect-collision folders of fresh episodes (one empty folder: "
                        "--episodes are collected into it first; default: out/collision_eval_PILOT_[COURSE_]SEED, "
                        "collected or resumed with these settings)")
    eval_c.add_argument("--weights",
                        help="predictor weights, a registered name or a path (default: the one trained beside the "
                             "shipped --pilot)")
    eval_c.add_argument("--policy-weights", help="the RL pilot the fresh episodes fly (name or path; default: the "
                                                 "shipped one, policy_mix; Table 5's: policy); --pilot rl only")
    eval_c.add_argument("--depth-weights", help="the depth CNN the fresh episodes are collected through (name or "
                                                "path; default: the pilot's, as collect-collision; a default "
                                                "folder collected through another is refused, naming it; "
                                                "refused with --data of collected folders)")
    eval_c.add_argument("--labels", choices=["collision", "failure"],
                        help="what a positive step leads to within the horizon (default: what the predictor was "
                             "trained on, its sidecar's labels)")
    eval_c.add_argument("--batches", type=int, default=25_000)
    eval_c.add_argument("--threshold", type=float, default=0.5)
    eval_c.add_argument("--workers", type=int, default=2)
    eval_c.add_argument("--json")
    eval_c.add_argument("--figure", help="reliability diagram + lead-time histogram PNG")
    _add_course_flag(eval_c)
    eval_c.set_defaults(func=_eval_collision)


def _add_reproduce(sub) -> None:
    rep = sub.add_parser("reproduce",
                         help="all the paper's tables from the shipped weights (or --retrain) -> REPORT.md")
    rep.add_argument("--episodes", type=int, default=1000, help="episodes of hybrid-expert and the final RL policy")
    rep.add_argument("--other-episodes", type=int, default=1000,
                     help="episodes of the other rows (hybrid-astar, expert-only, lambda 20/30 estimated, "
                          "lambda 20 true)")
    rep.add_argument("--sweep-episodes", type=int, default=100, help="episodes per threshold of the sweep")
    rep.add_argument("--sweep-thresholds", type=float, nargs="+", default=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9])
    rep.add_argument("--collision-episodes", type=int, default=1000,
                     help="fresh episodes per collision-predictor evaluation")
    rep.add_argument("--seed", type=int, default=10_000)
    rep.add_argument("--workers", type=int, default=2)
    rep.add_argument("--out", default="out/reproduce")
    rep.add_argument("--parts", nargs="+", choices=["depth", "policy", "collision", "systems", "sweep"])
    rep.add_argument("--retrain", action="store_true", help="train every network from scratch first (hours on 2 cores)")
    rep.add_argument("--weights", nargs="+", help="NAME=PATH overrides; NAME is a registered weights name "
                     "(depth, policy, policy_l20, collision_rl, collision_rl_4frame, ...: `monoavoid.list_weights()`)")
    rep.set_defaults(func=_reproduce)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="monoavoid", description=(monoavoid.__doc__ or "").split("\n")[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_demo, _add_evaluate, _add_evaluate_suite, _add_plot_episodes, _add_benchmark, _add_depth_commands,
                _add_policy_commands, _add_collision_commands, _add_train_safety, _add_sweep, _add_reproduce):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    passed_on: list[str] = []
    if "--" in argv and "sweep" in argv[:argv.index("--")]:  # `[-v] sweep ... -- ARGS`: the swept command's ARGS
        argv, passed_on = argv[:argv.index("--")], argv[argv.index("--") + 1:]
    args = build_parser().parse_args(argv)
    if passed_on:
        args.args = passed_on
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except (ValueError, OSError, RuntimeError) as error:  # WeightsError is a RuntimeError; OSError: disk, paths
        print(f"monoavoid {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # Everything written so far is kept (rows fsynced, shards and checkpoints atomic): say how to go on.
        if args.command == "evaluate" and not (args.json or args.csv):
            print("monoavoid evaluate: interrupted; nothing was written (no --json or --csv): give one to be able "
                  "to resume", file=sys.stderr)
        else:
            print(f"monoavoid {args.command}: interrupted; rerun the same command to resume from what was written",
                  file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
