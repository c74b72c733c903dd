"""Scan sets for learning: reading scan files and folders, and making real simulated scans of
primitives (the test and benchmark data until the object catalogue lands).

A *scan dict* is what ``kiip_drake.scanfile.load_scan`` returns (``occupancy`` (n,n,n) uint8,
``counts`` int32, ``label``, ``object``, ...), plus ``path`` when it came from a file and
``grasp_index`` (the scan's place among the scans of its label, 0-based, in file-name order)
so that "the first g grasps of each object" is well defined.
"""

from __future__ import annotations

import dataclasses as dc
import multiprocessing
import os
from pathlib import Path

import numpy as np

from kiip_drake.scanfile import ScanFileError, load_scan, save_scan


def expand_scan_paths(paths) -> list[Path]:
    """Scan files from ``paths``: files as given, folders searched recursively for ``*.npz``
    (sorted). Raises ScanFileError naming a path that does not exist or a folder with none."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.rglob("*.npz"))
            if not found:
                raise ScanFileError(f"{p}: folder has no scan files (*.npz)")
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise ScanFileError(f"{p}: no such scan file or folder")
    return out


def load_scans(paths, *, require_label=True) -> list[dict]:
    """Loads every scan under ``paths`` (files or folders), adds ``path`` and ``grasp_index``.
    A scan whose label is empty raises ScanFileError when ``require_label``."""
    scans = []
    for path in expand_scan_paths(paths):
        d = load_scan(path)
        d["path"] = str(path)
        if require_label and not d["label"]:
            raise ScanFileError(f"{path}: the scan has no label (learning needs one)")
        scans.append(d)
    return number_grasps(scans)


# An incomplete scan (one that ended in a fault) may still be learned with
# ``allow_incomplete`` if it has at least this many views (of the protocol's 20).
MIN_VIEWS_INCOMPLETE = 10


def check_scans_for_learning(scans: list[dict], *, allow_incomplete: bool = False,
                             min_views: int = MIN_VIEWS_INCOMPLETE) -> None:
    """Raises ValueError naming the first scan that must not be learned: one with no occupied
    voxel, or one that is incomplete (``complete`` False: the scan ended in a fault) unless
    ``allow_incomplete`` and it has at least ``min_views`` views."""
    if not scans:
        raise ValueError("no scans to learn from")
    for i, d in enumerate(scans):
        name = d.get("path") or f"scan #{i}"
        if not np.asarray(d["occupancy"]).any():
            raise ValueError(f"{name}: the scan has no occupied voxel (an empty scan); it "
                             "cannot be learned")
        if d.get("complete", True):
            continue
        views = len(d.get("stamps", ()))
        faults = "; ".join(d.get("faults", [])) or "no fault recorded"
        if not allow_incomplete:
            raise ValueError(f"{name}: the scan is incomplete ({views} views; {faults}); "
                             "refusing to learn it (--allow-incomplete accepts incomplete "
                             f"scans with at least {min_views} views)")
        if views < min_views:
            raise ValueError(f"{name}: the scan is incomplete with {views} views, fewer than "
                             f"the {min_views} that --allow-incomplete needs ({faults})")


def number_grasps(scans: list[dict]) -> list[dict]:
    """Sets ``grasp_index`` on scans that lack it: their order among scans of the same label."""
    seen: dict[str, int] = {}
    for d in scans:
        i = seen.get(d["label"], 0)
        d.setdefault("grasp_index", i)
        seen[d["label"]] = i + 1
    return scans


def grids_and_labels(scans: list[dict], class_names=None):
    """(occupancy (N,n,n,n) uint8, label indices (N,) int64, class names). ``class_names``
    defaults to the sorted distinct labels; a label outside a given list raises ValueError."""
    if not scans:
        raise ValueError("no scans")
    labels = [str(d["label"]) for d in scans]
    names = sorted(set(labels)) if class_names is None else [str(n) for n in class_names]
    index = {n: i for i, n in enumerate(names)}
    bad = sorted(set(labels) - set(index))
    if bad:
        raise ValueError(f"labels {bad} are not among the classes {names}")
    grids = np.stack([np.asarray(d["occupancy"], np.uint8) for d in scans])
    return grids, np.array([index[lab] for lab in labels], np.int64), names


# --- real simulated scans of primitives ---

# Five primitives of similar size (each fits a 10 cm crop when held), used as the learning
# tests' and benchmarks' object classes: name -> spec (metres).
PRIMITIVE_CLASSES = {
    "cube": "box:0.045,0.045,0.045",
    "slab": "box:0.06,0.025,0.07",
    "can": "cylinder:0.025,0.07",
    "puck": "cylinder:0.035,0.03",
    "ball": "sphere:0.03",
}


@dc.dataclass(frozen=True)
class ScanJob:
    """One simulated scan: the object ``spec`` held at grasp ``grasp_seed``, labelled ``label``;
    depth noise seeded with ``noise_seed``."""

    label: str
    spec: str
    grasp_seed: int
    noise_seed: int = 0

    def file_name(self) -> str:
        return f"{self.label}_g{self.grasp_seed:03d}_n{self.noise_seed}.npz"


def _run_job(job: ScanJob, out_dir: str | None, skip_faulted: bool = False):
    # Imported here: workers import Drake once, the parent need not.
    from kiip_drake.objects import parse_object_spec
    from kiip_drake.scan import build_sim_scan, run_scan
    from kiip_drake.station.sim import SimStationConfig

    if out_dir is not None:
        path = Path(out_dir) / job.file_name()
        if path.exists():
            try:
                return _tag(load_scan(path), job, path)
            except ScanFileError:
                path.unlink()  # a stale cache entry from an older format: scan again
    config = SimStationConfig()
    config.noise.seed = job.noise_seed
    result = run_scan(build_sim_scan(object_model=parse_object_spec(job.spec),
                                     grasp_seed=job.grasp_seed, station_config=config))
    if not result.complete:
        if skip_faulted:
            return None
        raise RuntimeError(f"scan of {job.spec} at grasp seed {job.grasp_seed} faulted: "
                           f"{result.faults}")
    result = dc.replace(result, label=job.label)
    if out_dir is not None:
        save_scan(path, result)
        return _tag(load_scan(path), job, path)
    d = {"occupancy": result.occupancy, "counts": result.counts, "label": job.label,
         "object": result.object, "voxel_size": result.voxel_size_m,
         "grid_origin_G": result.grid_origin_G, "X_GO": result.X_GO, "complete": True}
    return _tag(d, job, None)


def _tag(d: dict, job: ScanJob, path):
    d["grasp_seed"] = job.grasp_seed
    if path is not None:
        d["path"] = str(path)
    return d


def make_scans(jobs, *, out_dir=None, workers: int | None = None,
               skip_faulted: bool = False) -> list[dict]:
    """Runs the simulated scans ``jobs`` (ScanJob) in ``workers`` processes (default: the CPU
    count, at most 2) and returns their scan dicts in job order (``grasp_index`` numbered per
    label in that order). With ``out_dir``, scans are cached there as scan files and a job whose
    file exists is read instead of scanned (~2 s per scan otherwise). A scan that faults raises
    RuntimeError, or is left out with ``skip_faulted`` (and scanned again on the next call)."""
    jobs = list(jobs)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        out_dir = str(out_dir)
    workers = workers or min(2, os.cpu_count() or 1)
    todo = [j for j in jobs if out_dir is None or not (Path(out_dir) / j.file_name()).exists()]
    if workers > 1 and len(todo) > 1:
        # spawn, not fork: a fork of a process with threads (pytest-xdist's execnet, torch)
        # can deadlock in the child; each worker also gets fresh Drake/VTK state.
        with multiprocessing.get_context("spawn").Pool(min(workers, len(todo))) as pool:
            done = pool.starmap(_run_job, [(j, out_dir, skip_faulted) for j in todo])
        if out_dir is None:
            return number_grasps([d for d in done if d is not None])
        jobs = [j for j in jobs if j not in todo or done[todo.index(j)] is not None]
    scans = [_run_job(j, out_dir, skip_faulted) for j in jobs]  # cache hits if filled above
    scans = [d for d in scans if d is not None]
    return number_grasps(scans)


def primitive_jobs(classes=None, grasp_seeds=range(4), noise_seed=0) -> list[ScanJob]:
    """ScanJobs for each class of ``classes`` (name -> spec; default PRIMITIVE_CLASSES) at each
    grasp seed."""
    classes = PRIMITIVE_CLASSES if classes is None else classes
    return [ScanJob(name, spec, int(g), noise_seed) for name, spec in classes.items()
            for g in grasp_seeds]
