"""Pile-clearing benchmark: the issue's 3-seed check.

    python -m benchmarks.pile                       # seeds 0 1 2, learned classifier
    python -m benchmarks.pile --seeds 0 --classifier unknown --jobs 1

Each seed clears ``scenarios/lego_clutter.yaml``'s 5-object pile in dynamic fidelity (full
20-pose scans) and every per-object outcome of the episode's JSON report is checked against the
simulator's ground truth (where each object really is at the end, what each grasp really
lifted). The classifier is ``kiip demo``'s (``learning.pile_learning.learn``: 8 kinematic scans of each
structure and the shipped bank of labelled pile scans of other seeds, ``--pile-scans``; trained
once into a temporary folder and shared by the seeds), or ``unknown``
(everything to the discard bin), or one fitted on a ``kiip collect`` folder (``--train-data``).

Targets (issue 5): every pile cleared (all objects in bins), >= 90% of grasp attempts lift an
object, no disagreement with the ground truth. The report (stdout) is also written to
``benchmarks/results/pile.txt`` (``--out``); progress goes to stderr. With ``--jobs`` > 1 the
seeds run in parallel processes, so each one's wall time includes the others' load.

``--backend ray`` runs each seed as one Ray task (one CPU) on a local Ray instance of ``--jobs``
CPUs, or on the cluster at ``--ray-address`` (checked before anything runs, as ``kiip collect``
does: kiip_drake/ray_backend.py). The seeds' results are gathered in seed order, so the report
and the ``--json`` file are the local run's except for the times (wall, cpu, the profile) and the
header line. The learned classifier reaches the workers as checkpoint bytes through Ray's object
store, so its temporary folder need not be visible to them. The workers read ``--scenario``
and ``--train-data`` at the driver's (absolute) paths and need this venv's packages (a local
Ray's workers also find ``benchmarks`` through the driver's working directory): on a cluster of
several machines, the same checkout, venv and data at the same paths on each, or a shared
filesystem. Workers' stderr (progress, ``--verbose``) goes to Ray's worker logs, not the
terminal.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sys
import time
from pathlib import Path

from benchmarks._report import write_report
from kiip_drake.atomic import write_text_atomic
from kiip_drake.interrupts import (Interrupted, interrupts_as_exceptions, spawn_pool,
                                   temporary_directory)
from kiip_drake.ray_backend import check_ray_address, ray_map, ray_session

ROOT = Path(__file__).resolve().parent.parent
PILE = ROOT / "scenarios" / "lego_clutter.yaml"
LEARN = ROOT / "scenarios" / "lego_learn.yaml"
RESULTS = ROOT / "benchmarks" / "results" / "pile.txt"
MODEL = "model.ckpt"        # the classifier learn() trained, in the training scans' folder


def _classifier(spec: str, data_dir: str | None, model_bytes: bytes | None = None):
    if spec == "unknown":
        from kiip_drake.pile.classify import all_unknown
        return all_unknown, "unknown (every object to the discard bin)"
    if spec == "train-data":
        from kiip_drake.dataset import load_dataset
        from kiip_drake.pile.classify import PoseNormalizedNearestMean
        scans = load_dataset(data_dir)
        clf = PoseNormalizedNearestMean().fit([d["occupancy"] for d in scans],
                                              [d["manifest"]["label"] for d in scans])
        return clf, f"PoseNormalizedNearestMean on {len(scans)} scans of {data_dir}"
    # "learn": the model main() trained once with kiip demo's learn() (data_dir/MODEL), so
    # that every seed is judged by the same classifier (training picks its thread count from
    # the load, and a result depends on it) and none pays for the training again. On Ray the
    # checkpoint comes as bytes (model_bytes): a worker elsewhere cannot read the folder.
    from kiip_drake.learning.checkpoint import load_checkpoint
    from kiip_drake.pile.classify import from_trained_model
    model = (load_checkpoint(model_bytes, name=MODEL) if model_bytes is not None
             else load_checkpoint(Path(data_dir) / MODEL))
    return from_trained_model(model), model.metrics["description"]


def run_seed(seed: int, spec: str, data_dir: str | None, verbose: bool,
             scenario_path: Path = PILE, model_bytes: bytes | None = None) -> dict:
    """One episode (in a worker process or a Ray task): the report, the truth check and the
    times. ``model_bytes``: the learned classifier's checkpoint, instead of data_dir/MODEL."""
    import io

    from kiip_drake.scenario import load_scenario
    from kiip_drake.task.episode import run_episode
    from kiip_drake.task.report import print_table, truth_disagreements

    scenario = load_scenario(scenario_path)
    clf, desc = _classifier(spec, data_dir, model_bytes)
    print(f"[pile] seed {seed}: start", file=sys.stderr, flush=True)
    c0, w0 = time.process_time(), time.perf_counter()
    r = run_episode(scenario, seed=seed, classify=clf, name=Path(scenario_path).name,
                    log=sys.stderr if verbose else None)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    table = io.StringIO()
    print(f"seed {seed}:", file=table)
    print_table(r, table)
    doc = json.loads(json.dumps(r.to_json()))
    t = doc["totals"]
    print(f"[pile] seed {seed}: {t['cleared']}/{t['objects']} cleared, "
          f"{t['successful_attempts']}/{t['attempts']} grasps, {wall:.0f} s wall",
          file=sys.stderr, flush=True)
    return dict(seed=seed, doc=doc, bad=truth_disagreements(doc), wall_s=wall, cpu_s=cpu,
                table=table.getvalue(), classifier=desc, scans=r.scans)


def save_scans(rows, folder: Path, protocol) -> int:
    """Writes every grid the robot classified (``EpisodeResult.scans``) into the bank
    ``folder`` (learning/pile_bank.py); returns how many."""
    from kiip_drake.learning.pile_bank import save_pile_scans

    return sum(save_pile_scans(r["seed"], r["scans"], folder, protocol) for r in rows)


def _pile_scans(parser, arg: Path | None, seeds) -> Path | None:
    """The bank of labelled pile scans to learn from (None: none); parser.error for one that
    cannot be read or that holds scans of the ``seeds`` being run (a classifier must not have
    seen the episodes it is judged on)."""
    from kiip_drake.learning.pile_bank import PILE_SCANS, PileBankError, load_pile_scans

    if arg is not None and str(arg) == "none":
        return None
    folder = PILE_SCANS if arg is None else arg
    try:
        seen = {int(d["seed"]) for d in load_pile_scans(folder)}
    except PileBankError as e:
        parser.error(f"--pile-scans: {e}")
    if seen & set(seeds):
        parser.error(f"--pile-scans {folder} holds scans of pile seeds {sorted(seen & set(seeds))}"
                     ", which this run judges: pass another bank or 'none'")
    return folder


def profile_table(rows, out) -> None:
    """Where each seed's wall time went (EpisodeResult.profile): one row per measure, one
    column per seed; the phases (what the robot was doing, task.episode.PhaseClock) as wall
    s / robot s and their ratio."""
    profs = [r["doc"].get("profile", {}) for r in rows]
    keys = sorted({k for p in profs for k in p})
    plain = [k for k in keys if not k.startswith("phase.")]
    phases = sorted({k.split(".")[1] for k in keys if k.startswith("phase.")})
    width = max([len(k) for k in plain] + [len(f"phase {p}") for p in phases] + [8])
    out("where the wall time went (s; the planner's handlers run inside the task's "
        "simulation; a phase is wall s / robot s, and their ratio):")
    out(f"{'':<{width}}  " + "  ".join(f"{'seed ' + str(r['seed']):>22}" for r in rows))
    for k in plain:
        out(f"{k:<{width}}  " + "  ".join(f"{p.get(k, 0.0):>22.1f}" for p in profs))
    for ph in phases:
        cells = []
        for p in profs:
            w, t = p.get(f"phase.{ph}.wall_s", 0.0), p.get(f"phase.{ph}.robot_s", 0.0)
            ratio = f"{w / t:.2f}x" if t > 0 else "-"
            cells.append(f"{w:.1f} / {t:.1f} ({ratio})")
        out(f"{'phase ' + ph:<{width}}  " + "  ".join(f"{c:>22}" for c in cells))


def speed_line(rows, jobs: int) -> str:
    """Issue 14's two speed figures over the seeds: robot time per object (target <= 35 s) and
    the episodes' wall time over their robot time (target <= 0.25x with --jobs 1; with more
    jobs, each episode's wall time includes the others' load)."""
    robot = sum(r["doc"]["totals"]["sim_time_s"] for r in rows)
    wall = sum(r["wall_s"] for r in rows)
    objects = sum(r["doc"]["totals"]["objects"] for r in rows)
    if not objects or robot <= 0:
        return "robot time: no objects"
    per, ratio = robot / objects, wall / robot
    return (f"robot time {robot:.0f} s for {objects} objects = {per:.1f} s per object (issue 14's "
            f"target <= 35 s: {'MET' if per <= 35 else 'NOT MET'}); episode wall / robot time "
            f"{ratio:.2f}x (target <= 0.25x on one core"
            + (f": {'MET' if ratio <= 0.25 else 'NOT MET'})" if jobs == 1
               else f"; --jobs {jobs} shares the cores, not judged)"))


def phase_line(rows) -> str:
    """Robot time per object by phase (what the robot was doing, task.episode.PhaseClock),
    summed over the seeds, largest first: where issue 14's robot time per object goes."""
    objects = sum(r["doc"]["totals"]["objects"] for r in rows)
    total: dict = {}
    for r in rows:
        for k, v in r["doc"].get("profile", {}).items():
            if k.startswith("phase.") and k.endswith(".robot_s"):
                phase = k[len("phase."):-len(".robot_s")]
                total[phase] = total.get(phase, 0.0) + v
    if not objects or not total:
        return "robot time per object by phase: no phases"
    parts = [f"{ph} {t / objects:.1f}" for ph, t in sorted(total.items(), key=lambda kv: -kv[1])
             if t / objects >= 0.05]
    return "robot time per object by phase (s): " + ", ".join(parts)


def _run_seeds(args, spec: str, data_dir: str | None, finished) -> None:
    """Runs every seed, calling ``finished(row)`` as each one's episode ends: in this process
    (--jobs 1), in --jobs spawned processes, or (--backend ray) one Ray task per seed."""
    if args.backend == "ray":
        with ray_session(args.ray_address, args.jobs) as ray:
            model = None
            if spec == "learn":           # the checkpoint, once into the object store
                model = ray.put((Path(data_dir) / MODEL).read_bytes())
                data_dir = None
            elif data_dir is not None:    # a worker's working directory need not be ours
                data_dir = str(Path(data_dir).resolve())
            scenario = args.scenario.resolve()
            ray_map(run_seed, [(s, spec, data_dir, args.verbose, scenario, model)
                               for s in args.seeds], finished)
    elif args.jobs > 1:
        # multiprocessing.Pool, as kiip collect uses: leaving the block terminates the workers,
        # so a SIGINT or SIGTERM (raised here as Interrupted) stops the running episodes too.
        # (A ProcessPoolExecutor's workers outlived a SIGTERM of this process and ran their
        # episodes to the end.) One process per seed: pydrake never frees a Diagram that holds
        # Python systems, and a pile episode's is large.
        with spawn_pool(args.jobs, maxtasksperchild=1) as pool:
            for row in pool.imap_unordered(_run_seed_args, [
                    (s, spec, data_dir, args.verbose, args.scenario) for s in args.seeds]):
                finished(row)
    else:
        for s in args.seeds:
            finished(run_seed(s, spec, data_dir, args.verbose, args.scenario))


def _learn_classifier(data_dir: Path, protocol, pile_scans) -> float:
    """Collects kiip demo's training scans into ``data_dir``, trains its classifier there
    (``MODEL``) and returns the seconds it took."""
    from kiip_drake.learning.checkpoint import save_checkpoint
    from kiip_drake.learning.pile_learning import PILE_TRAINING_THREADS, learn

    print("[pile] collecting the training scans (kiip demo's learn())", file=sys.stderr,
          flush=True)
    w = time.perf_counter()
    # One torch thread, whatever the load (pile_learning.PILE_TRAINING_THREADS, learn's default
    # since session 28, and this benchmark's since session 23): the weights depend on the
    # thread count, and the load-dependent choice (train.auto_threads) gave runs different
    # classifiers (seed 127 at d3add1c and 8eac89f: the same events up to a 538-voxel scan,
    # answered at 0.83 by one and 0.70 by the other). So runs at two commits are judged by the
    # same classifier when their training scans are the same.
    _, info = learn(LEARN, data_dir, workers=max(1, min(2, os.cpu_count() or 1)),
                    log=None, protocol=protocol, pile_scans=pile_scans,
                    threads=PILE_TRAINING_THREADS)
    bank = (f" + {info['pile_scans']} labelled pile scans of {pile_scans}"
            if pile_scans is not None else "")
    model = info["model"]
    model.metrics["description"] = (
        f"kiip demo's learn(): OL-E2E on {info['scans']} kinematic scans{bank}; "
        f"{len(info['classes'])} classes; trained in {info['fit_s']:.0f} s")
    save_checkpoint(data_dir / MODEL, model)
    return time.perf_counter() - w


def _run_seed_args(args) -> dict:
    return run_seed(*args)


def _backend_note(args) -> str:
    if args.backend != "ray":
        return ""
    return f", on Ray at {args.ray_address}" if args.ray_address else ", on a local Ray"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--scenario", type=Path, default=PILE,
                   help="the pile scenario (default: scenarios/lego_clutter.yaml)")
    p.add_argument("--classifier", choices=["learn", "unknown"], default="learn")
    p.add_argument("--train-data", type=Path, default=None,
                   help="a kiip collect folder: fit the fallback classifier on it instead")
    p.add_argument("--jobs", type=int, default=1,
                   help="seeds run in parallel (with --backend ray and no --ray-address: the "
                   "local Ray instance's CPUs)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local processes, or one Ray task per seed. The learned classifier "
                   "reaches Ray's workers through its object store; on a multi-machine cluster "
                   "--scenario, --train-data, this checkout and its venv must be at the same "
                   "paths on every machine, e.g. a shared filesystem (benchmarks/pile.py's "
                   "docstring)")
    p.add_argument("--ray-address", default=None,
                   help="with --backend ray: an existing Ray cluster (HOST:PORT, ray://HOST:PORT "
                   "or auto; default: start a local Ray instance of --jobs CPUs)")
    p.add_argument("--out", type=Path, default=RESULTS, help="report file ('-': none)")
    p.add_argument("--json", type=Path, default=None, help="write the episode reports here")
    p.add_argument("--verbose", action="store_true", help="episode events on stderr")
    p.add_argument("--save-scans", type=Path, default=None,
                   help="write every grid the robot classified, with its true label, here "
                   "(a bank of pile scans to evaluate classifiers on)")
    p.add_argument("--pile-scans", type=Path, default=None,
                   help="a bank of labelled pile scans the classifier also learns from (default: "
                   "kiip demo's, learning/pile_bank.py PILE_SCANS; 'none': kinematic scans "
                   "only); refused when it holds scans of a seed being run")
    args = p.parse_args(argv)
    with interrupts_as_exceptions():
        try:
            return _main(p, args)
        except Interrupted as e:
            # The seeds that finished are already in --json (written as each one ends); the
            # training folder went with its block, and the workers with the pool's.
            print(f"[pile] {e}: stopped" + (f"; the finished seeds' reports are in {args.json}"
                                            if args.json else ""), file=sys.stderr, flush=True)
            return e.exit_code


def _main(p, args) -> int:
    """main() after the arguments are parsed."""
    if args.jobs < 1:
        p.error(f"--jobs {args.jobs}: expected an integer >= 1")
    if args.ray_address is not None:
        try:         # before the training and any episode: ray.init would retry for minutes
            check_ray_address(args.ray_address, args.backend)
        except ValueError as e:
            p.error(str(e))
    t0 = time.perf_counter()
    from kiip_drake.scenario import load_scenario
    scenario = load_scenario(args.scenario)
    protocol = scenario.protocol                          # the pile's crop, read once
    pile_scans = None
    if args.classifier == "learn" and not args.train_data:
        pile_scans = _pile_scans(p, args.pile_scans, args.seeds)
    spec = "train-data" if args.train_data else args.classifier
    data_dir = str(args.train_data) if args.train_data else None
    rows = []

    def finished(row):
        """Each seed's results are kept as it finishes (a long run cut short keeps them)."""
        rows.append(row)
        print(row["table"], file=sys.stderr, flush=True)
        # (On Ray a worker's own progress lines go to Ray's logs: this is the driver's.)
        print(f"[pile] {len(rows)}/{len(args.seeds)} seeds done, "
              f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        if args.json:
            write_text_atomic(args.json, json.dumps([r["doc"] for r in rows], indent=1))
        if args.save_scans:
            n = save_scans([row], args.save_scans, protocol)
            print(f"[pile] seed {row['seed']}: wrote {n} pile scans to {args.save_scans}",
                  file=sys.stderr, flush=True)

    learn_s = 0.0
    # The training folder is removed when the block ends: also on an error or an interrupt.
    with contextlib.ExitStack() as stack:
        if spec == "learn":
            data_dir = str(stack.enter_context(temporary_directory(prefix="kiip_pile_bench_")))
            learn_s = _learn_classifier(Path(data_dir), protocol, pile_scans)
        _run_seeds(args, spec, data_dir, finished)
    rows.sort(key=lambda r: args.seeds.index(r["seed"]))
    total = time.perf_counter() - t0

    lines = []
    out = lines.append
    load = os.getloadavg()
    out(f"pile benchmark ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"--jobs {args.jobs}{_backend_note(args)}, "
        f"load avg {load[0]:.2f}/{load[1]:.2f}/{load[2]:.2f} at the end)")
    where = args.scenario.resolve()
    shown = where.relative_to(ROOT) if where.is_relative_to(ROOT) else where
    n = (scenario.pile.num_objects if scenario.pile else 0) or len(scenario.objects)
    full = "full " if protocol.num_poses == 20 else ""     # KiipProtocol's default
    pile = scenario.pile
    if pile is not None and pile.stop_scan_min_views:
        full = (f"early-stopping (from view {pile.stop_scan_min_views} at confidence >= "
                f"{pile.stop_scan_confidence:.2f}) ")
    out(f"scenario {shown}: {n}-object piles, {full}{protocol.num_poses}-pose scans, dynamic "
        "fidelity (SAP, 2 ms)")
    out(f"classifier: {rows[0]['classifier']}"
        + (f" (training scans collected in {learn_s:.0f} s)" if learn_s else ""))
    out("")
    for r in rows:
        lines.extend(r["table"].rstrip("\n").split("\n"))
        out("")
    out(f"{'seed':>4}  {'cleared':>7}  {'own bin':>7}  {'attempts':>8}  {'lifted':>6}  "
        f"{'success':>7}  {'re-grasps':>9}  {'pushes':>6}  {'correct labels':>14}  "
        f"{'robot s':>7}  "
        f"{'wall s':>6}  {'cpu s':>6}  truth check")
    n_att = n_ok = n_corr = n_placed = n_obj = n_own = n_clear = 0
    for r in rows:
        t = r["doc"]["totals"]
        n_obj += t["objects"]
        n_own += t["own_bin"]
        n_clear += t["cleared"]
        n_att += t["attempts"]
        n_ok += t["successful_attempts"]
        n_corr += t["correct"]
        n_placed += t["placed"]
        rate = f"{t['grasp_success_rate']:.0%}" if t["attempts"] else "n/a"
        out(f"{r['seed']:>4}  {t['cleared']:>5}/{t['objects']}  {t['own_bin']:>5}/{t['objects']}  "
            f"{t['attempts']:>8}  "
            f"{t['successful_attempts']:>6}  {rate:>7}  {t.get('regrasps', 0):>9}  "
            f"{t.get('pushes', 0):>6}  "
            f"{t['correct']:>11}/{t['placed']:<2}  "
            f"{t['sim_time_s']:>7.0f}  {r['wall_s']:>6.0f}  {r['cpu_s']:>6.0f}  "
            f"{'ok' if not r['bad'] else '; '.join(r['bad'])}")
    out("")
    profile_table(rows, out)
    rate = n_ok / n_att if n_att else float("nan")
    cleared = all(r["doc"]["totals"]["cleared"] == r["doc"]["totals"]["objects"] for r in rows)
    truth_ok = not any(r["bad"] for r in rows)
    out(f"grasp success over all seeds: {n_ok}/{n_att} = {rate:.0%} (target >= 90%: "
        f"{'MET' if rate >= 0.9 else 'NOT MET'}); every pile cleared: "
        f"{'MET' if cleared else 'NOT MET'}; truth checks: {'ok' if truth_ok else 'FAILED'}; "
        f"labels correct {n_corr}/{n_placed} (not a target here)")
    if n_obj:
        out(f"objects in a bin {n_clear}/{n_obj} = {n_clear / n_obj:.0%} (issue 16's target >= "
            f"95%), in their own class bin {n_own}/{n_obj} = {n_own / n_obj:.0%} (>= 90%)")
    out(speed_line(rows, args.jobs))
    out(phase_line(rows))
    out(f"benchmark wall time {total:.0f} s")
    write_report("\n".join(lines) + "\n", args.out)
    if args.json:
        write_text_atomic(args.json, json.dumps([r["doc"] for r in rows], indent=1))
    return 0 if rate >= 0.9 and cleared and truth_ok else 1


if __name__ == "__main__":
    sys.exit(main())
