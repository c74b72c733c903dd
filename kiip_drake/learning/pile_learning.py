"""Learning the pile's classes from the robot's own scans, as ``kiip demo`` and ``kiip run
--learn`` do: scans collected from top-down grasps (as the pile episode picks), OL-E2E trained
on them, and the ``classify`` callable the pile task takes."""

from __future__ import annotations

import dataclasses as dc
import sys
import time
from pathlib import Path

from kiip_drake.dataset import collect, load_dataset
from kiip_drake.learning.crop import check_crop, crop_of_scans
from kiip_drake.learning.pile_bank import as_training_scan, load_pile_scans
from kiip_drake.learning.datasets import grids_and_labels
from kiip_drake.learning.train import TrainConfig, train_classifier
from kiip_drake.pile.classify import from_trained_model
from kiip_drake.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
LEARN = ROOT / "scenarios" / "lego_learn.yaml"
PILE = ROOT / "scenarios" / "lego_clutter.yaml"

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


# The open-set margin of the pile's classifier (its detector's: the canonical frame's shape
# match, whose default 1.3 was set on kiip reproduce's scans, or openset.py's 1.2). Calibrated
# on the robot's own pile scans, seeds 10-13 of scenarios/lego_clutter.yaml with its crop
# (benchmarks.pile --save-scans; not the benchmark's seeds 0-9): at 1.3, 4 of 20 scans of
# known structures were flagged unknown and went to the discard bin, all with a distance /
# threshold of 1.05-1.13; at 2.0 none. Scans of the five household objects held the same way
# (3 each, new to this classifier) stay unknown at 2.0: their ratios at 1.3 are 3.2-6.2.
PILE_OPENSET_MARGIN = 2.0

# Optimizer steps of the pile's OL-E2E (TrainConfig.min_steps; the default 200 is kiip
# reproduce's). Every step sees freshly varied grids, and 40-70 training scans at batch 16 with
# the default got ~200 steps: too few to fit the variation. Judged on the 50 pile scans of
# benchmarks.pile seeds 0-9 (top label right, mean of training seeds 0-2, two draws of 8
# kinematic scans per structure; with the bank as shipped then, 32 pile scans of seeds 20-27):
# kinematic only 69% / 57% at 200 steps, 73% / 67% at 800, 81% / 68% at 1600; kinematic +
# bank 75% / 76%, 81% / 82%, 83% / 86%. 3200 steps gave no more (hand-run, 2 learn seeds:
# 84% / 81% on seeds 20-27's scans, as at 1600). Training on 40 kinematic scans and the
# shipped bank takes 50-100 s on a core.
PILE_TRAINING_STEPS = 1600

# Torch CPU threads of the pile's training. The trained weights depend on the thread count, and
# train.auto_threads picks it from the machine's load: before session 28 kiip demo trained on
# two threads on an idle machine and benchmarks.pile on one (since session 23), so their
# classifiers differed on the same scans (the demo's cross at 0.86 as lego/ell in session 26;
# benchmark seed 0, the same pile, answered 0.78 and re-grasped). One thread gives one
# classifier on every machine. It costs time on an idle machine: kiip demo's training (40
# kinematic scans and the bank) took 33-38 s on one thread against 25-27 s on two (session 28:
# the demo's own run and two hand-run fits each way); with the other core busy two threads
# gain nothing (train.auto_threads).
PILE_TRAINING_THREADS = 1


def usable_training_scans(scans):
    """The scans a classifier may learn from (see MIN_TRAINING_VOXELS)."""
    return [d for d in scans if d["complete"]
            or int((d["occupancy"] > 0).sum()) >= MIN_TRAINING_VOXELS]


def fit_classifier(scans, *, steps: int = PILE_TRAINING_STEPS,
                   threads: int | None = PILE_TRAINING_THREADS):
    """OL-E2E (kiip_drake.learning; input frame chosen from the scans) trained on labelled
    scan dicts for at least ``steps`` optimizer steps, its open-set margin the pile's
    (``PILE_OPENSET_MARGIN``), the scans' crop recorded. ``threads``: torch's CPU threads
    (``PILE_TRAINING_THREADS``; None: ``train.auto_threads``, which depends on the load: the
    trained weights depend on the thread count). Returns (classify callable for the episode,
    TrainedModel)."""
    grids, labels, names = grids_and_labels(scans)
    model = train_classifier("ol-e2e", grids, labels, names,
                             config=TrainConfig(openset_margin=PILE_OPENSET_MARGIN,
                                                min_steps=steps, threads=threads))
    model.crop = crop_of_scans(scans)
    return from_trained_model(model), model


def pile_training_scans(folder, protocol, labels) -> list[dict]:
    """The labelled pile scans of the bank ``folder`` (learning/pile_bank.py) as training scans,
    checked (ValueError): their crop must be ``protocol``'s and their labels among ``labels``
    (the learning scenario's classes: a pile scan teaches how a known class looks when a pile
    pick holds it, not a new class)."""
    bank = load_pile_scans(folder)
    check_crop(crop_of_scans(bank), protocol, f"the pile scans of {folder}")
    other = sorted({d["true_label"] for d in bank} - set(labels))
    if other:
        raise ValueError(f"the pile scans of {folder} are labelled {other}, which the learning "
                         f"scenario does not teach (its classes: {sorted(labels)})")
    return [as_training_scan(d) for d in bank]


def learning_scenario(learn_scenario_path, scans_per_object=8,
                      grasp_selection: str | None = PILE_GRASPS, seed: int | None = None,
                      protocol=None):
    """The scenario that ``learn`` collects, validated (ValueError, ConfigError): a command
    checks it and its data folder (``dataset.check_collectable``) before any work.
    ``protocol``: the scanning protocol of the scans the classifier will judge (the pile
    scenario's: its crop), instead of the learning scenario's own."""
    scenario = load_scenario(learn_scenario_path)
    scenario = dc.replace(scenario, grasps_per_object=scans_per_object,
                          seed=scenario.seed if seed is None else int(seed),
                          grasp_selection=grasp_selection or scenario.grasp_selection,
                          protocol=scenario.protocol if protocol is None else protocol,
                          objects=[dc.replace(o, grasps=0) for o in scenario.objects])
    scenario.validate()
    return scenario


def collect_training_scans(scenario, data_dir, *, workers=2, log=sys.stderr):
    """Collects the scans of ``scenario`` (``learning_scenario``'s) that ``learn`` trains on
    into ``data_dir`` (resumable). Returns (the usable scan dicts, collection seconds)."""
    t0 = time.perf_counter()
    collect(scenario, data_dir, workers=workers, progress=log is not None)
    t_collect = time.perf_counter() - t0
    return usable_training_scans(load_dataset(data_dir)), t_collect


def learn(learn_scenario_path, data_dir, *, scans_per_object=8, workers=2, log=sys.stderr,
          grasp_selection: str | None = PILE_GRASPS, seed: int | None = None, protocol=None,
          pile_scans=None, threads: int | None = PILE_TRAINING_THREADS):
    """Collects ``scans_per_object`` scans of each object of the learning scenario into
    ``data_dir`` (resumable) and trains OL-E2E on them. Returns (classifier, info dict).
    ``grasp_selection``: how the training grasps are drawn (default ``PILE_GRASPS``, top-down
    picks as the pile episode makes them; None: the scenario's own, spread over each
    object's grasp axes for the shipped one). ``seed``: the scenario's seed instead of its own
    (other grasps and noise). ``protocol``: the pile scenario's (its crop and grid), so that
    the training scans are the grids the pile's scans will be (see ``learning_scenario``).
    ``pile_scans``: a bank folder of the robot's labelled pile scans (learning/pile_bank.py,
    e.g. its ``PILE_SCANS``) learned from as well, checked before the collection starts.
    ``threads``: as ``fit_classifier``'s."""
    scenario = learning_scenario(learn_scenario_path, scans_per_object, grasp_selection, seed,
                                 protocol)
    extra = (pile_training_scans(pile_scans, scenario.protocol,
                                 {scenario.label_of(o) for o in scenario.objects})
             if pile_scans is not None else [])
    scans, t_collect = collect_training_scans(scenario, data_dir, workers=workers, log=log)
    clf, model = fit_classifier(scans + extra, threads=threads)
    return clf, dict(model=model, scans=len(scans), pile_scans=len(extra),
                     classes=model.class_names,
                     collect_s=t_collect,
                     grasp_selection=scenario.grasp_selection,
                     fit_s=model.metrics["train_seconds"],
                     train_accuracy=model.metrics["train_accuracy"],
                     input_frame=model.input_frame)
