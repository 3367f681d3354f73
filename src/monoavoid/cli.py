"""The `monoavoid` command: parses arguments, builds a config, calls one library function. No logic here."""

from __future__ import annotations

import argparse
import json
import logging
import sys

import monoavoid  # noqa: F401 - sets MUJOCO_GL before anything imports mujoco


def _demo(args: argparse.Namespace) -> int:
    from monoavoid.system.demo import DemoConfig, run_demo

    result = run_demo(DemoConfig(pilot=args.pilot, seed=args.seed, out_dir=args.out, video_format=args.format))
    print(f"outcome: {result.outcome} after {result.steps} steps (course seed {args.seed}, {args.pilot} pilot)")
    print(f"video:   {result.video}")
    print(f"plot:    {result.plot}")
    print(f"summary: {result.summary}")
    return 0


def _benchmark(args: argparse.Namespace) -> int:
    from monoavoid.system.benchmark import BenchmarkConfig, run_benchmark

    results = run_benchmark(
        BenchmarkConfig(steps=args.steps, resets=args.resets, one_core=not args.all_cores), json_path=args.json
    )
    print(json.dumps(results, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="monoavoid", description=monoavoid.__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="fly one course; write a video, a top-down plot and a summary")
    demo.add_argument("--pilot", choices=["dodge", "straight"], default="dodge",
                      help="dodge: scripted pilot on true depth; straight: flies straight ahead")
    demo.add_argument("--seed", type=int, default=0, help="course seed (default 0)")
    demo.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    demo.add_argument("--format", choices=["mp4", "gif"], default="mp4", help="video format")
    demo.set_defaults(func=_demo)

    bench = sub.add_parser("benchmark", help="environment speed and memory figures")
    bench.add_argument("--json", help="write the figures to this JSON file")
    bench.add_argument("--steps", type=int, default=300, help="env steps to time")
    bench.add_argument("--resets", type=int, default=300, help="resets to time and to measure memory over")
    bench.add_argument("--all-cores", action="store_true", help="do not pin to one core")
    bench.set_defaults(func=_benchmark)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError, RuntimeError) as error:
        print(f"monoavoid {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
