"""``aril bench [--json] [--quick]``."""

from __future__ import annotations

import argparse

from aril.cli import print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``bench`` command."""
    p = sub.add_parser(
        "bench",
        help="measure env, physics, monitor, retraining, evaluation and a Table 1 seed",
        description="Time aril's costs side by side on this machine: gymnasium-robotics' "
        "step() against raw mj_step, the monitor of every estimator at batch 1, a retrain on "
        "6000 transitions, a lockstep evaluation, and one seed of 1-cube Table 1 at the paper "
        "preset (skipped with --quick). Medians over repeated trials, with their spread.",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument(
        "--quick",
        action="store_true",
        help="fewer trials and no Table 1 seed (about a minute); the sizes stay the same",
    )
    p.add_argument(
        "--from-records",
        metavar="DIR",
        help="instead, the sweep_floor_ratio of a finished run: its jobs' wall times over "
        "their physics steps x physics_step_us (measured now, per task)",
    )
    p.add_argument(
        "--kernels",
        action="store_true",
        help="instead, what the deterministic kernel mode (--deterministic) costs: training "
        "and evaluation timed under both modes, alternately, in fresh processes",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    p.set_defaults(handler=_bench)


def _bench(args: argparse.Namespace) -> int:
    # Here, not at the top: aril.bench loads torch (seconds), which the parser, built for
    # every aril command, must not pay for.
    from aril.bench import format_table, run_bench

    if args.from_records:
        return _from_records(args)
    if args.kernels:
        return _kernels(args)
    result = run_bench(quick=args.quick, progress=not args.no_progress)
    if args.json:
        print_json(result)
    else:
        print(format_table(result))
    return 0


def _from_records(args: argparse.Namespace) -> int:
    # Function-level for the same reason as above (aril.bench loads torch).
    from aril.bench.sweep import from_records

    out = from_records(args.from_records)
    if args.json:
        print_json(out)
        return 0
    print(
        f"sweep_floor_ratio {out['sweep_floor_ratio']:.2f}: {out['jobs']} jobs, "
        f"{out['wall_s']:.0f} s of job wall time over {out['physics_floor_s']:.0f} s of "
        f"physics ({out['physics_steps']} steps)"
    )
    if out.get("sweep_compute_floor_ratio") is not None:
        print(
            f"sweep_compute_floor_ratio {out['sweep_compute_floor_ratio']:.2f}: the same over "
            f"physics plus {out.get('training_floor_s', 0.0):.0f} s of training GEMM floor"
        )
    for task, us in out["physics_step_us"].items():
        print(f"  physics_step_us[{task}] = {us:.0f} (measured now)")
    for exp, v in out["by_experiment"].items():
        print(f"  {exp}: {v['ratio']:.2f} ({v['wall_s']:.0f} s over {v['physics_floor_s']:.0f} s)")
    if out["load_avg_1m"] > (out["cores"] or 1):
        print(
            f"  warning: load average {out['load_avg_1m']:.1f} on {out['cores']} cores: "
            "physics_step_us is inflated, so the ratio is too low; re-run on a quiet machine"
        )
    if out["skipped"]:
        print(f"  skipped {len(out['skipped'])} records without timings: {out['skipped'][:3]}")
    return 0


def _kernels(args: argparse.Namespace) -> int:
    # Function-level for the same reason as above (aril.bench loads torch).
    from aril.bench.kernel_cost import measure_kernel_cost
    from aril.bench.timing import machine_info, progress_printer  # loads torch too

    trials = 1 if args.quick else 3
    out = {
        "bench": machine_info(),
        **measure_kernel_cost(trials, progress_printer(not args.no_progress)),
    }
    if args.json:
        print_json(out)
        return 0
    d, k, r = out["default"], out["deterministic"], out["ratio"]
    print(f"kernel modes on {out['bench']['cpu']}, medians of {trials} trial(s) each")
    print(f"  {'':<22}{'default':>10}{'deterministic':>15}{'ratio':>8}")
    print(
        f"  {'retrain_s':<22}{d['retrain_s']:>10.2f}{k['retrain_s']:>15.2f}{r['retrain_s']:>8.2f}"
    )
    print(
        f"  {'eval_us_per_step':<22}{d['eval_us_per_step']:>10.0f}"
        f"{k['eval_us_per_step']:>15.0f}{r['eval_us_per_step']:>8.2f}"
    )
    return 0
