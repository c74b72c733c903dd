"""``kiip demo``: the paper's LEGO experiment end to end. The robot learns the five LEGO
structures from 8 scans of each (kinematic-fidelity scans, as ``kiip collect`` makes them) and
from its own labelled scans of other piles (the shipped bank, learning/pile_bank.py), then
clears a pile of their rebuilt versions (dynamic fidelity: pick, scan, classify, bin) and
prints the per-object table."""

import contextlib
import json
import sys
import time
from pathlib import Path

from kiip_drake.validate import (int_range_arg, output_dir_arg, output_file_arg,
                                 positive_int_arg, seed_arg)
from kiip_drake.viz import add_meshcat_arguments

# The scenarios (also learning.pile_learning's); the heavy modules are imported in run().
ROOT = Path(__file__).resolve().parents[2]
LEARN = ROOT / "scenarios" / "lego_learn.yaml"
PILE = ROOT / "scenarios" / "lego_clutter.yaml"

MAX_GRASPS = 10000      # kiip_drake.scenario.MAX_GRASPS (not imported here: it loads Drake)


def register(subparsers):
    p = subparsers.add_parser("demo", help="learn five LEGO structures from 8 scans each, then "
                              "clear a pile of their rebuilt versions (make demo)")
    p.add_argument("--seed", type=seed_arg, default=0, help="pile seed")
    p.add_argument("--scans-per-object", type=int_range_arg(1, MAX_GRASPS), default=8)
    p.add_argument("--data", type=output_dir_arg(), default=None,
                   help="folder for the training scans (reused when it holds them; default: "
                        "a temporary folder)")
    p.add_argument("--workers", type=positive_int_arg, default=2, help="parallel training scans")
    p.add_argument("--json", type=output_file_arg(".json"), default=None,
                   help="write the episode report here")
    p.add_argument("--no-pile-scans", action="store_true",
                   help="learn from the kinematic scans only, not also from the shipped bank of "
                   "the robot's labelled scans of other piles (data/pile_scans)")
    add_meshcat_arguments(p)        # --meshcat, --html: the pile episode in Meshcat
    p.set_defaults(func=run)


def run(args) -> int:
    from kiip_drake.atomic import write_text_atomic
    from kiip_drake.dataset import check_collectable
    from kiip_drake.interrupts import temporary_directory
    from kiip_drake.learning.pile_bank import PILE_SCANS
    from kiip_drake.learning.pile_learning import learn, learning_scenario
    from kiip_drake.scenario import load_scenario
    from kiip_drake.task.episode import run_episode
    from kiip_drake.task.report import print_table
    from kiip_drake.viz import episode_meshcat

    try:
        viz = episode_meshcat.episode_session_from_args(args)   # a no-op without the options
        scenario = load_scenario(PILE)
        if args.data is not None:    # e.g. a folder that holds another scenario's dataset
            check_collectable(learning_scenario(LEARN, args.scans_per_object,
                                                protocol=scenario.protocol), args.data,
                              workers=args.workers)
    except ValueError as e:
        print(f"kiip demo: error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        data = args.data
        if data is None:     # removed on the way out, also on SIGINT / SIGTERM (cli.main)
            data = stack.enter_context(temporary_directory(prefix="kiip_demo_"))
        print(f"1. learning {LEARN.name}: {args.scans_per_object} scans per structure "
              f"(kinematic fidelity) -> {data}", file=sys.stderr)
        clf, info = learn(LEARN, Path(data), scans_per_object=args.scans_per_object,
                          workers=args.workers, protocol=scenario.protocol,  # the pile's crop
                          pile_scans=None if args.no_pile_scans else PILE_SCANS)
    print(f"   {info['scans']} scans of {len(info['classes'])} classes in "
          f"{info['collect_s']:.0f} s, and {info['pile_scans']} labelled scans of other piles"
          f"; OL-E2E ({info['input_frame']} frame) trained in "
          f"{info['fit_s']:.2f} s, training accuracy {info['train_accuracy']:.2f}", file=sys.stderr)
    print(f"2. clearing the pile of {PILE.name} (seed {args.seed}, dynamic fidelity)",
          file=sys.stderr)
    with viz.running():
        result = run_episode(scenario, seed=args.seed, classify=clf, name=PILE.name,
                             viz=viz.viz)
    print_table(result)
    if args.json:
        write_text_atomic(args.json, json.dumps(result.to_json(), indent=1))
    print(f"demo wall time {time.perf_counter() - t0:.0f} s")
    viz.hold()
    t = result.totals()
    return 0 if t["cleared"] == t["objects"] else 1
