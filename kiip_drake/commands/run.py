"""``kiip run SCENARIO``: clear a scenario's pile in simulation (dynamic fidelity) and print a
per-object table: true label, predicted label, confidence, grasp attempts, scan time."""

import math
import sys
from pathlib import Path

from kiip_drake.viz import add_meshcat_arguments


def register(subparsers):
    p = subparsers.add_parser("run", help="clear a scenario's pile: pick, scan, classify, bin")
    p.add_argument("scenario", type=Path, help="scenario YAML with a 'pile:' section")
    p.add_argument("--seed", type=int, default=None, help="pile seed (default: the "
                   "scenario's seed)")
    p.add_argument("--json", type=Path, default=None, help="write the episode report here")
    add_meshcat_arguments(p)        # --meshcat, --html: the episode in Meshcat
    g = p.add_mutually_exclusive_group()
    g.add_argument("--train-data", type=Path, default=None,
                   help="a kiip collect folder: train OL-E2E on its scans")
    g.add_argument("--learn", type=Path, default=None,
                   help="a learning scenario: collect its scans first, then fit on them")
    p.add_argument("--scans-per-object", type=int, default=8, help="with --learn")
    p.add_argument("--quiet", action="store_true", help="no event log on stderr")
    p.set_defaults(func=run)


def print_table(result, stream=None):
    out = stream or sys.stdout
    print(f"\n{'object':<8}{'true label':<16}{'predicted':<16}{'conf':>6}{'attempts':>9}"
          f"{'scan robot s':>13}{'scan wall s':>12}  outcome (ground truth)", file=out)
    for o in result.objects:
        conf = "" if math.isnan(o.confidence) else f"{o.confidence:.2f}"
        pred = (o.predicted + ("?" if o.unknown else "")) or "-"
        print(f"{o.name:<8}{o.true_label:<16}{pred:<16}{conf:>6}{o.attempts:>9}"
              f"{o.scan_sim_s:>13.1f}{o.scan_wall_s:>12.1f}  {o.outcome} "
              f"({o.final_location})", file=out)
    t = result.totals()
    rate = "n/a" if math.isnan(t["grasp_success_rate"]) else f"{t['grasp_success_rate']:.0%}"
    acc = "n/a" if math.isnan(t["accuracy"]) else f"{t['accuracy']:.0%}"
    print(f"\ntotals: {t['cleared']}/{t['objects']} objects in bins, {t['correct']}/"
          f"{t['placed']} classified correctly ({acc}), grasp attempts {t['attempts']} of "
          f"which {t['successful_attempts']} lifted an object ({rate}); "
          f"{t['sim_time_s']:.0f} s robot time in {t['wall_time_s']:.0f} s wall", file=out)


def _all_unknown(occupancy):
    from kiip_drake.pile.classify import UNKNOWN
    return UNKNOWN, 0.0, True


def run(args) -> int:
    import json
    import tempfile

    from kiip_drake.config import ConfigError
    from kiip_drake.task.episode import run_episode
    from kiip_drake.scenario import load_scenario
    from kiip_drake.viz.episode_meshcat import episode_session_from_args

    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as e:
        print(f"kiip run: error: {e}", file=sys.stderr)
        return 2
    if scenario.pile is None:
        print(f"kiip run: error: {args.scenario} has no 'pile:' section (see "
              "kiip_drake/pile/config.py)", file=sys.stderr)
        return 2
    try:
        viz = episode_session_from_args(args)   # a no-op session without --meshcat / --html
    except ValueError as e:
        print(f"kiip run: error: {e}", file=sys.stderr)
        return 2
    classify = _all_unknown
    if args.train_data or args.learn:
        from kiip_drake.commands.demo import fit_classifier, learn
        from kiip_drake.dataset import load_dataset
        if args.train_data:
            scans = [d for d in load_dataset(args.train_data) if d["complete"]]
            classify, _ = fit_classifier(scans)
        else:
            with tempfile.TemporaryDirectory(prefix="kiip_learn_") as tmp:
                classify, _ = learn(args.learn, Path(tmp),
                                    scans_per_object=args.scans_per_object)
    else:
        print("kiip run: no classifier given (--learn / --train-data): every object goes to "
              "the discard bin", file=sys.stderr)
    seed = scenario.seed if args.seed is None else args.seed
    with viz.running():
        result = run_episode(scenario, seed=seed, classify=classify, name=str(args.scenario),
                             log=None if args.quiet else sys.stderr, viz=viz.viz)
    print_table(result)
    if args.json:
        args.json.write_text(json.dumps(result.to_json(), indent=1))
        print(f"wrote {args.json}")
    viz.hold()
    return 0
