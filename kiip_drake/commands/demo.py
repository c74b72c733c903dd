"""``kiip demo``: the paper's LEGO experiment end to end. The robot learns the five LEGO
structures from 8 scans of each (kinematic-fidelity scans, as ``kiip collect`` makes them),
then clears a pile of their rebuilt versions (dynamic fidelity: pick, scan, classify, bin) and
prints the per-object table."""

import sys
import tempfile
import time
from pathlib import Path

from kiip_drake.viz import add_meshcat_arguments

ROOT = Path(__file__).resolve().parents[2]
LEARN = ROOT / "scenarios" / "lego_learn.yaml"
PILE = ROOT / "scenarios" / "lego_clutter.yaml"


def register(subparsers):
    p = subparsers.add_parser("demo", help="learn five LEGO structures from 8 scans each, then "
                              "clear a pile of their rebuilt versions (also: kiip with no "
                              "arguments)")
    p.add_argument("--seed", type=int, default=0, help="pile seed")
    p.add_argument("--scans-per-object", type=int, default=8)
    p.add_argument("--data", type=Path, default=None,
                   help="folder for the training scans (reused when it holds them; default: "
                        "a temporary folder)")
    p.add_argument("--workers", type=int, default=2, help="parallel training scans")
    p.add_argument("--json", type=Path, default=None, help="write the episode report here")
    add_meshcat_arguments(p)        # --meshcat, --html: the pile episode in Meshcat
    p.set_defaults(func=run)


# A training scan is used when complete or, if a fault marked it incomplete, when it still
# holds this many voxels: a small structure held at the fingertips (top-down grasps) hides
# behind the fingers in several views -- the pile episode classifies such scans all the same.
MIN_TRAINING_VOXELS = 30

# How the demo's training grasps are drawn (scenario.py GRASP_SELECTIONS): the way the pile
# episode will hand the structures to the classifier -- picked from above off the table, in a
# resting pose, held at the fingertips. Measured on 15 scans made in lego_clutter episodes
# (seeds 0-2), OL-E2E trained on 8 scans per structure: spread grasps 53% top label, 20% in
# their own bin, 53% "unknown"; top-down grasps 73% / 73% / 13% (60-73% over 3 training
# seeds), with the same collection time.
PILE_GRASPS = "top-down"


def usable_training_scans(scans):
    """The scans a classifier may learn from (see MIN_TRAINING_VOXELS)."""
    return [d for d in scans if d["complete"]
            or int((d["occupancy"] > 0).sum()) >= MIN_TRAINING_VOXELS]


def fit_classifier(scans):
    """OL-E2E (kiip_drake.learning; input frame chosen from the scans) trained on labelled
    scan dicts. Returns (classify callable for the episode, TrainedModel)."""
    from kiip_drake.learning.datasets import grids_and_labels
    from kiip_drake.learning.train import train_classifier
    from kiip_drake.pile.classify import from_trained_model

    grids, labels, names = grids_and_labels(scans)
    model = train_classifier("ol-e2e", grids, labels, names)
    return from_trained_model(model), model


def learn(learn_scenario_path, data_dir, *, scans_per_object=8, workers=2, log=sys.stderr,
          grasp_selection: str | None = PILE_GRASPS):
    """Collects ``scans_per_object`` scans of each object of the learning scenario into
    ``data_dir`` (resumable) and trains OL-E2E on them. Returns (classifier, info dict).
    ``grasp_selection``: how the training grasps are drawn (default ``PILE_GRASPS``, top-down
    picks as the pile episode makes them; None: the scenario's own, spread over each
    object's grasp axes for the shipped one)."""
    import dataclasses as dc

    from kiip_drake.dataset import collect, load_dataset
    from kiip_drake.scenario import load_scenario

    scenario = load_scenario(learn_scenario_path)
    scenario = dc.replace(scenario, grasps_per_object=scans_per_object,
                          grasp_selection=grasp_selection or scenario.grasp_selection,
                          objects=[dc.replace(o, grasps=0) for o in scenario.objects])
    scenario.validate()
    t0 = time.perf_counter()
    collect(scenario, data_dir, workers=workers, progress=log is not None)
    t_collect = time.perf_counter() - t0
    scans = usable_training_scans(load_dataset(data_dir))
    clf, model = fit_classifier(scans)
    return clf, dict(scans=len(scans), classes=model.class_names, collect_s=t_collect,
                     grasp_selection=scenario.grasp_selection,
                     fit_s=model.metrics["train_seconds"],
                     train_accuracy=model.metrics["train_accuracy"],
                     input_frame=model.input_frame)


def run(args) -> int:
    import json

    from kiip_drake.commands.run import print_table
    from kiip_drake.task.episode import run_episode
    from kiip_drake.scenario import load_scenario
    from kiip_drake.viz.episode_meshcat import episode_session_from_args

    try:
        viz = episode_session_from_args(args)   # a no-op session without --meshcat / --html
    except ValueError as e:
        print(f"kiip demo: error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    tmp = None
    data = args.data
    if data is None:
        tmp = tempfile.TemporaryDirectory(prefix="kiip_demo_")
        data = Path(tmp.name)
    print(f"1. learning {LEARN.name}: {args.scans_per_object} scans per structure "
          f"(kinematic fidelity) -> {data}", file=sys.stderr)
    clf, info = learn(LEARN, data, scans_per_object=args.scans_per_object,
                      workers=args.workers)
    print(f"   {info['scans']} scans of {len(info['classes'])} classes in "
          f"{info['collect_s']:.0f} s; OL-E2E ({info['input_frame']} frame) trained in "
          f"{info['fit_s']:.2f} s, training accuracy {info['train_accuracy']:.2f}", file=sys.stderr)
    scenario = load_scenario(PILE)
    print(f"2. clearing the pile of {PILE.name} (seed {args.seed}, dynamic fidelity)",
          file=sys.stderr)
    with viz.running():
        result = run_episode(scenario, seed=args.seed, classify=clf, name=PILE.name,
                             viz=viz.viz)
    print_table(result)
    if args.json:
        args.json.write_text(json.dumps(result.to_json(), indent=1))
    print(f"demo wall time {time.perf_counter() - t0:.0f} s")
    if tmp is not None:
        tmp.cleanup()
    viz.hold()
    t = result.totals()
    return 0 if t["cleared"] == t["objects"] else 1
