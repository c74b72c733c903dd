"""``kiip reproduce household|lego``: the paper's experiments (Tables 1 and 2) in simulation.

household: train on 8 grasps per object (scenarios/household_learn.yaml), test on 20 other
grasps per object (scenarios/household_test.yaml). lego: train on 1, 2, 4, 8, 16 grasps per
structure (scenarios/lego_learn.yaml), test on the rebuilt structures at 20 random grasps each
(scenarios/lego_test.yaml). Scans are collected once into --data (resumable) and reused;
``--backend ray`` collects them on Ray (a local instance, or ``--ray-address``'s cluster) as
``kiip collect --backend ray`` does, with the same files, so the same results.
``--train-scenario`` / ``--test-scenario`` replace the experiment's scenario files (its grip
counts and table stay): e.g. the LEGO protocol on structures of one's own, built from YAML
object files (``kiip_drake/objects/yaml_object.py``; ``benchmarks/lego_new/`` has five).
"""

import contextlib
import dataclasses as dc
import json
import sys
import time
from pathlib import Path

from kiip_drake.validate import output_dir_arg, output_file_arg, positive_int_arg, seed_arg

ROOT = Path(__file__).resolve().parent.parent.parent
EXPERIMENTS = {
    "household": dict(train="household_learn.yaml", test="household_test.yaml", grips=[8],
                      title="Household objects (paper Table 1)"),
    "lego": dict(train="lego_learn.yaml", test="lego_test.yaml", grips=[1, 2, 4, 8, 16],
                 title="LEGO structures, tested on rebuilt structures (paper Table 2)"),
}
# The paper's overall accuracies (Tables 1 and 2), network -> {grips: accuracy}.
PAPER = {
    "household": {"fg": {8: 0.80}, "fg-ol": {8: 0.80}, "ol-e2e": {8: 0.80}},
    "lego": {"fg": {1: .40, 2: .40, 4: .20, 8: .20, 16: .00},
             "fg-ol": {1: .60, 2: .40, 4: .60, 8: .40, 16: .60},
             "ol-e2e": {1: .60, 2: .60, 4: .40, 8: .60, 16: .60}},
}
PAPER_SECONDS = {"lego": {"fg-ol": {1: 22.5, 2: 21.5, 4: 20.5, 8: 43.5, 16: 62.5},
                          "ol-e2e": {1: 14, 2: 15, 4: 14, 8: 16.5, 16: 29.5}}}


def register(subparsers):
    p = subparsers.add_parser("reproduce", help="the paper's experiments in simulation")
    p.add_argument("experiment", choices=sorted(EXPERIMENTS))
    p.add_argument("--seed", type=seed_arg, default=0,
                   help="scenario seed offset: training and test scans and training")
    p.add_argument("--data", type=output_dir_arg(), default="data",
                   help="where the scan datasets are collected (default ./data)")
    p.add_argument("--workers", type=positive_int_arg, default=2,
                   help="parallel scans (processes, or Ray CPUs of a local Ray instance)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="where the scans are collected (training runs here either way)")
    p.add_argument("--ray-address", default=None,
                   help="with --backend ray: an existing Ray cluster (default: start a local "
                        "Ray instance for the run)")
    p.add_argument("--networks", default="fg,fg-ol,ol-e2e",
                   help="comma-separated subset of fg, fg-ol, ol-e2e")
    p.add_argument("--fg", type=output_file_arg(".pt"), help="pretrained FG checkpoint (default: $KIIP_FG or "
                   "~/.kiip/fg.pt, pretrained on the procedural corpus if missing)")
    p.add_argument("--no-open-set", action="store_true",
                   help="skip the open-set run (each class held out of OL-E2E's training)")
    p.add_argument("--train-scenario", type=Path, default=None,
                   help="a scenario file to train on instead of the experiment's own "
                        "(household_learn.yaml, lego_learn.yaml)")
    p.add_argument("--test-scenario", type=Path, default=None,
                   help="a scenario file to test on instead of the experiment's own "
                        "(household_test.yaml, lego_test.yaml)")
    p.add_argument("--json", type=output_file_arg(".json"), help="write the results as JSON")
    p.add_argument("--plots", type=output_dir_arg(), help="folder for table.md, accuracy_vs_grips.png, "
                   "confusion.png")
    p.set_defaults(func=run)


def scenario_files(experiment: str, train=None, test=None) -> dict:
    """{"train": path, "test": path}: the experiment's scenario files, or ``train`` / ``test``
    instead. Each is loaded here (a malformed file is a ValueError naming it before anything
    is collected), the training file must have as many grasps per object as the experiment's
    largest grip count, and the test labels must be among the training's: a test label the
    training never saw could only be wrong."""
    from kiip_drake.scenario import load_scenario
    exp = EXPERIMENTS[experiment]
    files = {"train": Path(train) if train else ROOT / "scenarios" / exp["train"],
             "test": Path(test) if test else ROOT / "scenarios" / exp["test"]}
    labels = {}
    for part, path in files.items():
        if not path.is_file():
            raise ValueError(f"--{part}-scenario {path}: no such file")
        try:
            sc = load_scenario(path)
        except Exception as e:      # ConfigError, yaml errors, unknown objects: all name it
            raise ValueError(f"--{part}-scenario {path}: {e}") from e
        if sc.pile is not None or not sc.objects:
            raise ValueError(f"--{part}-scenario {path}: expected a scan scenario with "
                             "objects (no 'pile:' section)")
        labels[part] = {sc.label_of(o) for o in sc.objects}
        few = part == "train" and [o.name for o in sc.objects
                                   if sc.grasps_of(o) < max(exp["grips"])]
        if few:
            raise ValueError(f"--train-scenario {path}: the {experiment} experiment trains on "
                             f"up to {max(exp['grips'])} grasps per object; {few} have fewer")
    if labels["test"] - labels["train"]:
        raise ValueError(f"the test scenario {files['test']} has labels the training "
                         f"scenario {files['train']} does not: "
                         f"{sorted(labels['test'] - labels['train'])}")
    return files


def _dataset(path, seed, data, workers, log, *, backend="local", ray_address=None):
    """The complete scans of the scenario file ``path`` (its seed offset by ``seed``),
    collected into ``data`` (resumable) with ``backend``, as load_dataset dicts."""
    from kiip_drake.dataset import collect
    from kiip_drake.learning.reproduce import complete_scans
    from kiip_drake.scenario import load_scenario
    path = Path(path)
    scenario = load_scenario(path)
    scenario = dc.replace(scenario, seed=scenario.seed + seed)
    out = data / f"{path.stem}_seed{scenario.seed}"
    log(f"collecting {path.name} (seed {scenario.seed}) into {out}"
        + (f" on Ray ({ray_address or 'local instance'})" if backend == "ray" else ""))
    collect(scenario, out, workers=workers, backend=backend, ray_address=ray_address)
    return complete_scans(out)


def _fg(path, log):
    from kiip_drake.learning.checkpoint import load_checkpoint, save_checkpoint
    from kiip_drake.learning.pretrain import default_fg_path, pretrain_fg, pretraining_data
    path = path or default_fg_path()
    if not path.exists():
        grids, labels, names, source = pretraining_data(None)
        log(f"no FG checkpoint at {path}: pretraining on the {source}")
        t0 = time.perf_counter()
        save_checkpoint(path, pretrain_fg(grids, labels, names, source=source))
        log(f"pretrained FG in {time.perf_counter() - t0:.1f} s -> {path}")
    return load_checkpoint(path)


@contextlib.contextmanager
def _ray_for_the_run(args, log):
    """With --backend ray and no --ray-address: one local Ray instance for both datasets
    (collect reuses an initialised Ray instead of starting its own each time)."""
    if args.backend != "ray" or args.ray_address:
        yield
        return
    import ray
    log(f"starting a local Ray instance ({args.workers} CPUs)")
    ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


def run(args) -> int:
    from kiip_drake.learning.reproduce import reproduce, write_outputs
    from kiip_drake.learning.networks import NETWORK_KINDS

    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    exp = EXPERIMENTS[args.experiment]
    networks = [n.strip() for n in args.networks.split(",") if n.strip()]
    bad = [n for n in networks if n not in NETWORK_KINDS]
    if bad:
        print(f"kiip reproduce: error: unknown networks {bad}; expected {NETWORK_KINDS}",
              file=sys.stderr)
        return 2
    try:
        files = scenario_files(args.experiment, args.train_scenario, args.test_scenario)
    except ValueError as e:
        print(f"kiip reproduce: error: {e}", file=sys.stderr)
        return 2
    with _ray_for_the_run(args, log):
        train, test = [_dataset(files[part], args.seed, args.data, args.workers, log,
                                backend=args.backend, ray_address=args.ray_address)
                       for part in ("train", "test")]
    fg = _fg(args.fg, log).module if any(n != "ol-e2e" for n in networks) else None
    from kiip_drake.learning.train import TrainConfig
    own = args.train_scenario is not None or args.test_scenario is not None
    title = (f"{args.experiment}'s protocol on {files['train'].name} / {files['test'].name} "
             "(not the paper's objects)") if own else exp["title"]
    result = reproduce(train, test, exp["grips"], networks=networks, fg=fg,
                       config=TrainConfig(seed=args.seed), title=title)
    print(result.table())
    print(f"\n{'network':>8}{'grips':>6}{'ours':>8}{'paper':>8}{'ours s':>8}{'paper s':>9}"
          f"{'train':>7}{'test':>6}")
    for r in result.rows:
        # The paper's figures are for its own objects only.
        paper = None if own else PAPER[args.experiment].get(r.network, {}).get(r.grips)
        psec = None if own else PAPER_SECONDS.get(args.experiment, {}).get(r.network, {}).get(
            r.grips)
        secs = "NA" if r.train_seconds is None else f"{r.train_seconds:.2f}"
        print(f"{r.network:>8}{r.grips:>6}{r.accuracy:>8.1%}"
              f"{(f'{paper:.0%}' if paper is not None else '-'):>8}{secs:>8}"
              f"{(f'{psec:g}' if psec else 'NA'):>9}{r.num_train:>7}{r.num_test:>6}")
    print("(paper: 1 test grasp per object on a real HSR, training times on a GPU; ours: "
          f"{len(test) // max(1, len(result.class_names))} test grasps per object in "
          "simulation, training on 2 CPU cores)")
    open_rows = []
    if "ol-e2e" in networks and not args.no_open_set:
        from kiip_drake.learning.reproduce import open_set, open_set_table
        grips = max(exp["grips"])
        open_rows = open_set(train, test, grips=grips, config=TrainConfig(seed=args.seed),
                             log=log)
        print(f"\n### Open set: OL-E2E with one category held out of training ({grips} "
              "grips of the others)\n")
        print(open_set_table(open_rows))
    if args.plots:
        written = write_outputs(result, args.plots)
        from kiip_drake.plots import plot_confusion
        best = [r for r in result.rows if r.network == "ol-e2e"] or result.rows
        row = max(best, key=lambda r: r.grips)
        written.append(plot_confusion(row.confusion, result.class_names,
                                      args.plots / "confusion.png",
                                      title=f"{row.network} {row.grips} grips"))
        print("wrote " + ", ".join(str(p) for p in written))
    if args.json:
        from kiip_drake.atomic import write_text_atomic
        write_text_atomic(args.json, json.dumps({**result.to_json(), "open_set": [
            dc.asdict(r) for r in open_rows]}, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0
