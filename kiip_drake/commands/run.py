"""``kiip run SCENARIO``: clear a scenario's pile in simulation (dynamic fidelity) and print a
per-object table: true label, predicted label, confidence, grasp attempts, scan time. With
``--backend ros`` or ``lcm`` (or a scenario whose station is ``!Ros`` or ``!Lcm``) the same task
Diagram runs on the robot over ROS 1 or LCM (``task.hardware``): the robot's table, no ground
truth, exit code 1 on a named fault (the report is written in every case)."""

import json
import sys

from kiip_drake.scenario import scenario_arg
from kiip_drake.validate import (dataset_dir_arg, input_dir_arg, input_file_arg,
                                 output_dir_arg, output_file_arg, positive_int_arg, seed_arg)
from kiip_drake.viz import add_meshcat_arguments

# The heavy modules (the task Diagram, torch) are imported when the command runs, not when the
# CLI starts: every `kiip` command registers this parser, and a `kiip scan` on the robot should
# not pay for them.

def register(subparsers):
    p = subparsers.add_parser("run", help="clear a scenario's pile: pick, scan, classify, bin")
    p.add_argument("scenario", type=input_file_arg, help="scenario YAML with a 'pile:' section")
    p.add_argument("--seed", type=seed_arg, default=None, help="pile seed (default: the "
                   "scenario's seed)")
    p.add_argument("--json", type=output_file_arg(".json"), default=None,
                   help="write the episode report here")
    p.add_argument("--backend", choices=("sim", "ros", "lcm"), default=None,
                   help="sim: the dynamic simulation in this process; ros / lcm: the robot "
                   "(or kiip sim-robot --ros / --lcm --scenario) over ROS 1 / LCM, on the "
                   "scenario's !Ros / !Lcm station or the default one (default: the "
                   "scenario's station)")
    add_meshcat_arguments(p)        # --meshcat, --html: the episode in Meshcat
    g = p.add_mutually_exclusive_group()
    g.add_argument("--train-data", type=dataset_dir_arg, default=None,
                   help="a kiip collect folder: train OL-E2E on its scans")
    g.add_argument("--model", type=input_file_arg, default=None,
                   help="a checkpoint from kiip train (e.g. OL-E2E) to classify with")
    g.add_argument("--learn", type=scenario_arg, default=None,
                   help="a learning scenario: collect its scans first, then fit on them")
    p.add_argument("--scans-per-object", type=positive_int_arg, default=8, help="with --learn")
    p.add_argument("--pile-scans", type=input_dir_arg, default=None,
                   help="with --learn: also learn from this bank of labelled pile scans "
                   "(learning/pile_bank.py; kiip demo's is data/pile_scans/lego_clutter, made "
                   "in simulation: on the robot, a bank of its own scans)")
    p.add_argument("--save-scans", type=output_dir_arg(), default=None,
                   help="save the grids the robot classified into this bank folder "
                   "(learning/pile_bank.py), one seed<S>_attempt<A>.npz each; in simulation "
                   "labelled with what the hand held, on the robot unlabelled (label them "
                   "with kiip label-scans, then learn from them with --pile-scans)")
    p.add_argument("--quiet", action="store_true", help="no event log on stderr")
    p.set_defaults(func=run)


def run(args) -> int:
    from kiip_drake.atomic import write_text_atomic
    from kiip_drake.config import ConfigError
    from kiip_drake.dataset import load_dataset
    from kiip_drake.interrupts import temporary_directory
    from kiip_drake.learning.checkpoint import load_checkpoint
    from kiip_drake.learning.crop import check_crop, crop_of_scans
    from kiip_drake.learning.pile_bank import scans_of_seed
    from kiip_drake.learning.pile_learning import fit_classifier, learn
    from kiip_drake.pile.classify import all_unknown, from_trained_model
    from kiip_drake.scenario import load_scenario
    from kiip_drake.station.factory import check_task_station
    from kiip_drake.station.lcm import LcmStationConfig
    from kiip_drake.station.sim import SimStationConfig
    from kiip_drake.task.episode import run_episode
    from kiip_drake.task.report import print_table
    from kiip_drake.viz import episode_meshcat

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
        scenario = with_backend(scenario, args.backend)
        check_task_station(scenario.station)
        if (isinstance(scenario.station, LcmStationConfig)
                and scenario.station.lcm_url.startswith("memq:")):
            raise ValueError(f"station !Lcm: lcm_url {scenario.station.lcm_url!r} reaches only "
                             "this process, where no robot runs; use the robot's udpm:// URL")
        if not isinstance(scenario.station, SimStationConfig) and (args.meshcat or args.html):
            raise ValueError("--meshcat / --html show the simulation's ground truth; on the "
                             "robot (--backend ros / lcm) there is none")
    except ValueError as e:
        print(f"kiip run: error: {args.scenario}: {e}", file=sys.stderr)
        return 2
    try:
        viz = episode_meshcat.episode_session_from_args(args)   # a no-op without the options
    except ValueError as e:
        print(f"kiip run: error: {e}", file=sys.stderr)
        return 2
    if args.pile_scans is not None and args.learn is None:
        print("kiip run: error: --pile-scans goes with --learn (the bank is learned from "
              "beside the learning scenario's scans)", file=sys.stderr)
        return 2
    classify = all_unknown
    if args.model:
        try:
            model = load_checkpoint(args.model)
            # Before the robot moves: a model of another crop cannot judge these grids.
            check_crop(model.crop, scenario.protocol, "the model's training scans")
            classify = from_trained_model(model)
        except ValueError as e:         # CheckpointError: missing, corrupt, pickled, ...
            print(f"kiip run: error: --model {args.model}: {e}", file=sys.stderr)
            return 2
    elif args.train_data or args.learn:
        if args.train_data:
            try:
                scans = [d for d in load_dataset(args.train_data) if d["complete"]]
                if scans:
                    check_crop(crop_of_scans(scans), scenario.protocol, "the training data")
            except ValueError as e:            # ScanFileError too
                print(f"kiip run: error: --train-data {args.train_data}: {e}", file=sys.stderr)
                return 2
            if not scans:
                print(f"kiip run: error: --train-data {args.train_data}: no complete scan to "
                      "learn from", file=sys.stderr)
                return 2
            classify, _ = fit_classifier(scans)
        else:
            try:
                with temporary_directory(prefix="kiip_learn_") as tmp:
                    classify, _ = learn(args.learn, tmp, scans_per_object=args.scans_per_object,
                                        protocol=scenario.protocol,     # the pile's crop
                                        pile_scans=args.pile_scans)
            except ValueError as e:        # the bank: unreadable, another crop or classes
                print(f"kiip run: error: --pile-scans {args.pile_scans}: {e}", file=sys.stderr)
                return 2
    else:
        print("kiip run: no classifier given (--model / --learn / --train-data): every object "
              "goes to the discard bin", file=sys.stderr)
    seed = scenario.seed if args.seed is None else args.seed
    if args.save_scans is not None and scans_of_seed(args.save_scans, seed):
        print(f"kiip run: error: --save-scans {args.save_scans} already holds scans of seed "
              f"{seed} ({scans_of_seed(args.save_scans, seed)[0].name}, ...): give this run "
              "another --seed (on the robot: the run's number)", file=sys.stderr)
        return 2
    if not isinstance(scenario.station, SimStationConfig):
        return _run_on_robot(args, scenario, seed, classify)
    with viz.running():
        result = run_episode(scenario, seed=seed, classify=classify, name=str(args.scenario),
                             log=None if args.quiet else sys.stderr, viz=viz.viz)
    print_table(result)
    _save_scans(args, result, seed, scenario.protocol)
    if args.json:
        write_text_atomic(args.json, json.dumps(result.to_json(), indent=1))
        print(f"wrote {args.json}")
    viz.hold()
    return 0


def _save_scans(args, result, seed, protocol) -> None:
    """--save-scans: the episode's classified grids into the bank folder."""
    if args.save_scans is None:
        return
    from kiip_drake.learning.pile_bank import save_pile_scans

    n = save_pile_scans(seed, result.scans, args.save_scans, protocol)
    unlabelled = sum(not sc["true_label"] for sc in result.scans)
    print(f"wrote {n} pile scan(s) to {args.save_scans}"
          + (f" ({unlabelled} unlabelled: kiip label-scans {args.save_scans} LABELS.yaml)"
             if unlabelled else ""))


def with_backend(scenario, backend):
    """The scenario on ``--backend``: ``sim`` keeps a !Sim station (or puts the default
    dynamic one in place of a robot's), ``ros`` / ``lcm`` keep a !Ros / !Lcm station (or put
    the default config in place of another), None keeps the scenario's."""
    import dataclasses as dc

    from kiip_drake.station.lcm import LcmStationConfig
    from kiip_drake.station.ros import RosStationConfig
    from kiip_drake.station.sim import SimStationConfig

    kinds = {"sim": (SimStationConfig, lambda: SimStationConfig(fidelity="dynamic")),
             "ros": (RosStationConfig, RosStationConfig),
             "lcm": (LcmStationConfig, LcmStationConfig)}
    if backend is None:
        return scenario
    if backend not in kinds:
        raise ValueError(f"--backend {backend!r}: expected one of {sorted(kinds)}")
    kind, default = kinds[backend]
    if isinstance(scenario.station, kind):
        return scenario
    return dc.replace(scenario, station=default())


def _run_on_robot(args, scenario, seed, classify) -> int:
    """``kiip run --backend ros|lcm``: the task Diagram on the robot (task.hardware). Exit
    code 0 when the planner finished, 1 on a fault (the report is written either way)."""
    from kiip_drake.atomic import write_text_atomic
    from kiip_drake.task.hardware import RobotFault, run_on_robot

    def write_report(run):       # called in every case: done, fault, interrupt
        if args.json:
            write_text_atomic(args.json, json.dumps(run.to_json(), indent=1))
            print(f"wrote {args.json}", file=sys.stderr, flush=True)
        _save_scans(args, run.result, seed, scenario.protocol)

    try:
        run = run_on_robot(scenario, seed=seed, classify=classify, name=str(args.scenario),
                           write_report=write_report,
                           log=None if args.quiet else sys.stderr)
    except (RobotFault, RuntimeError, ImportError) as e:
        print(f"kiip run: error: {e}", file=sys.stderr)
        return 2
    run.print_table()
    if run.fault:
        if args.quiet:   # the runner's log has it otherwise
            print(f"FAULT: {run.fault}", file=sys.stderr)
        return 1
    return 0
