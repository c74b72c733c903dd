"""Scan datasets: ``collect`` runs a scenario's scans (in parallel, locally or on Ray) into a
folder of scan files plus a manifest.

- Deterministic: each scan's grasp and noise seeds are a pure function of the scenario seed,
  the object and the grasp index (``scenario.scan_seeds``), and scan files are written with
  reproducible bytes, so the same scenario gives the same files and checksums whichever backend
  or worker count runs it.
- Resumable: a scan file is written atomically; on a re-run every item whose file exists,
  reads back whole, is complete and has the scenario's protocol digest is kept, and only the
  rest are scanned. The manifest is written (atomically) at the end from the files themselves.
"""

import dataclasses as dc
import functools
import json
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

from kiip_drake.interrupts import spawn_pool
from kiip_drake.scanfile import ScanFileError, file_sha256, load_scan, save_scan

MANIFEST = "manifest.json"


@dc.dataclass(frozen=True)
class ScanItem:
    """One scan of a scenario: ``name`` (object), ``label``, ``grasp_index``, seeds, file."""

    name: str
    label: str
    grasp_index: int
    grasp_seed: int
    noise_seed: int
    relpath: str


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_")


_SELECTION_TAGS = {"random": "", "spread": "s", "top-down": "t"}


def plan(scenario) -> list[ScanItem]:
    """Every scan of the scenario, in a fixed order."""
    from kiip_drake.scenario import scan_seeds
    items = []
    for entry in scenario.objects:
        label = scenario.label_of(entry)
        for k in range(scenario.grasps_of(entry)):
            grasp_seed, noise_seed = scan_seeds(scenario.seed, entry.name, k)
            # Spread (or top-down) grasps are other scans than random ones: their own file
            # names, so that a folder collected one way is never taken as done another way.
            tag = _SELECTION_TAGS[scenario.grasp_selection]
            items.append(ScanItem(entry.name, label, k, grasp_seed, noise_seed,
                                  f"{_safe(label)}/{_safe(Path(entry.name).name)}"
                                  f"__g{k:03d}{tag}.npz"))
    return items


@functools.lru_cache(maxsize=4)
def _scenario_from_yaml(text: str):
    from pydrake.common.yaml import yaml_load_typed
    from kiip_drake.scenario import Scenario
    return yaml_load_typed(schema=Scenario, data=text)


def scan_item(item: ScanItem, scenario_yaml: str, out_dir: str) -> str:
    """Runs one scan and writes its file; returns the file's relative path. Runs in workers,
    which get the scenario as YAML text (Drake's config structs do not pickle)."""
    from kiip_drake.scan import run_scan

    result = run_scan(item_scan(item, _scenario_from_yaml(scenario_yaml)))
    result.label = item.label
    save_scan(Path(out_dir) / item.relpath, result)
    return item.relpath


def item_scan(item: ScanItem, scenario):
    """The simulated scan (``scan.SimScan``, not yet run) of one planned item of
    ``scenario``: its object, grasp and noise seeds, in kinematic fidelity."""
    import numpy as np

    from kiip_drake.objects.catalogue import get_object
    from kiip_drake.objects.grasp import sample_top_down_grasp
    from kiip_drake.robot import HsrKinematics
    from kiip_drake.scan import build_sim_scan
    from kiip_drake.scenario import grasp_kind

    # In-hand scans are kinematic-fidelity scans even for a pile scenario whose station is
    # dynamic (its `station:` serves `kiip run`; see scenarios/lego_clutter.yaml).
    station = dc.replace(scenario.station, fidelity="kinematic",
                         noise=dc.replace(scenario.station.noise, seed=item.noise_seed))
    kind, family = grasp_kind(scenario.grasp_selection, item.grasp_index)
    obj = get_object(item.name)
    grasp = (sample_top_down_grasp(obj, HsrKinematics(), np.random.default_rng(item.grasp_seed))
             if kind == "top-down" else None)
    return build_sim_scan(object_model=obj, grasp_seed=item.grasp_seed,
                          protocol=scenario.protocol, station_config=station,
                          grasp_axis_family=family, grasp=grasp)


def _is_done(path: Path, digest: str) -> bool:
    if not path.exists():
        return False
    try:
        d = load_scan(path)
    except ScanFileError:
        return False
    return d["complete"] and d.get("protocol_digest") == digest


class Progress:
    """A one-line progress bar with rate and ETA on stderr."""

    def __init__(self, total: int, done: int = 0, stream=None, label="scans"):
        self.total, self.done, self.label = total, done, label
        self.start_done, self.t0 = done, time.perf_counter()
        self.stream = stream
        self.show()

    def step(self, n=1):
        self.done += n
        self.show()

    def show(self):
        out = self.stream or sys.stderr
        elapsed = time.perf_counter() - self.t0
        rate = (self.done - self.start_done) / elapsed if elapsed > 0 else 0.0
        left = self.total - self.done
        eta = f"{int(left / rate) // 60}:{int(left / rate) % 60:02d}" if rate > 0 else "--:--"
        width = 30
        filled = int(width * self.done / max(1, self.total))
        print(f"\r[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} "
              f"{self.label}  {rate:.2f}/s  ETA {eta}", end="\n" if left == 0 else "",
              file=out, flush=True)


# pydrake never frees a Diagram that holds Python systems (~19 MB per scan), so long runs go
# through worker processes that are replaced after this many scans (with 16, kiip demo's two
# collection workers reached 1.7 GB together; with 10, 1.4 GB in the same 50 s).
SCANS_PER_WORKER_PROCESS = 10


def _scan_item_args(args):
    return scan_item(*args)


def _run_local(todo, scenario_yaml, out_dir, workers, on_done):
    if workers <= 1 and len(todo) <= SCANS_PER_WORKER_PROCESS:
        for item in todo:
            on_done(scan_item(item, scenario_yaml, out_dir))
        return
    workers = min(workers, len(todo))   # no idle processes (a typo of 100000 would start them)
    # multiprocessing.Pool, not concurrent.futures: ProcessPoolExecutor(max_tasks_per_child=...)
    # deadlocks on Python 3.11 when it replaces a worker (seen here: a collect stalled at 32 of
    # 80 scans). Workers ignore Ctrl-C: the parent stops them as the block unwinds.
    with spawn_pool(workers, maxtasksperchild=SCANS_PER_WORKER_PROCESS) as pool:
        args = [(item, scenario_yaml, out_dir) for item in todo]
        for relpath in pool.imap_unordered(_scan_item_args, args):
            on_done(relpath)


def _run_ray(todo, scenario, out_dir, workers, on_done, address):
    from kiip_drake.ray_backend import ray_map, ray_session
    with ray_session(address, workers):
        ray_map(scan_item, [(item, scenario, out_dir) for item in todo], on_done)


def check_collectable(scenario, out_dir, *, workers: int = 1, backend: str = "local"):
    """Raises ValueError (naming the value) for anything ``collect`` could only find out after
    it has started: a bad backend or worker count, a station that is not simulated, an output
    path that is a file or cannot be written."""
    from kiip_drake.scenario import Sim
    from kiip_drake.validate import check_output_dir

    if backend not in ("local", "ray"):
        raise ValueError(f"backend {backend!r}: expected 'local' or 'ray'")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers = {workers!r}: expected an integer >= 1")
    if not isinstance(scenario.station, Sim):
        raise ValueError(f"collect simulates its scans: the scenario's station must be !Sim, "
                         f"not !{type(scenario.station).__name__} (scan on the robot with "
                         "`kiip scan --backend lcm|ros`)")
    scenario.validate()
    check_output_dir(out_dir, what="dataset folder")
    items = plan(scenario)
    seen = {}
    for it in items:
        if it.relpath in seen:
            raise ValueError(f"scenario objects {seen[it.relpath].name!r} and {it.name!r} "
                             f"(labels {seen[it.relpath].label!r}, {it.label!r}) would both "
                             f"write {it.relpath!r}: give them distinct names or labels")
        seen[it.relpath] = it
    _check_same_dataset(scenario, Path(out_dir), items)


def _check_same_dataset(scenario, out: Path, items):
    """A folder that already holds a dataset is resumed (with more or fewer grasps) only by a
    scenario of the same seed, protocol and objects: another seed or protocol would keep or
    overwrite scans that the manifest then misdescribes, and another object list would drop
    the old objects' scans from the manifest."""
    path = out / MANIFEST
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text())
        objects = {(r["label"], r["object"]) for r in old["scans"]}
        seed, digest, n = old["seed"], old["protocol_digest"], len(old["scans"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"dataset folder '{out}': {MANIFEST} is not a readable dataset "
                         f"manifest ({e}); collect into a new folder") from None
    unplanned = sorted(objects - {(it.label, it.name) for it in items})
    if seed != scenario.seed:
        why = f"seed {seed}, not {scenario.seed}"
    elif digest != scenario.protocol.digest():
        why = "another protocol"
    elif unplanned:
        why = (f"{len(unplanned)} object(s) that this scenario does not list, e.g. "
               f"{unplanned[0][1]!r} labelled {unplanned[0][0]!r}")
    else:
        return
    raise ValueError(f"dataset folder '{out}' holds another scenario's dataset "
                     f"({n} scans in its {MANIFEST}: {why}); collect into a new folder (a "
                     "re-run of the same scenario resumes)")


def _remove_own_temporaries(out: Path, items):
    """Removes the temporaries that this dataset's atomic writes leave when stopped mid-write
    (``.NAME.*.tmp`` beside each planned scan file and the manifest), and nothing else: the
    folder may be one with other files in it."""
    patterns = [(out, ".manifest.*.tmp")] + [
        ((out / it.relpath).parent, f".{Path(it.relpath).name}.*.tmp") for it in items]
    for folder, pattern in patterns:
        if folder.is_dir():
            for stale in folder.glob(pattern):
                stale.unlink(missing_ok=True)


def collect(scenario, out_dir, *, workers: int = 1, backend: str = "local",
            ray_address: str | None = None, progress: bool = True) -> dict:
    """Runs every scan of ``scenario`` not already in ``out_dir``; writes the manifest.
    Returns the manifest dict. Everything that can be checked is checked before the folder is
    created (``check_collectable``); a folder this call created is removed again if the run
    fails or is interrupted before any scan file was written."""
    check_collectable(scenario, out_dir, workers=workers, backend=backend)
    out = Path(out_dir)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        return _collect_into(scenario, out, workers, backend, ray_address, progress)
    except BaseException:
        _remove_own_temporaries(out, plan(scenario))   # of workers stopped mid-write
        if created and not any(p.is_file() for p in out.rglob("*")):
            shutil.rmtree(out, ignore_errors=True)
        raise


def _collect_into(scenario, out: Path, workers, backend, ray_address, progress) -> dict:
    items = plan(scenario)
    _remove_own_temporaries(out, items)   # of a killed run
    digest = scenario.protocol.digest()
    todo = [it for it in items if not _is_done(out / it.relpath, digest)]
    bar = Progress(len(items), len(items) - len(todo), stream=None if progress else open(
        os.devnull, "w"))
    on_done = lambda _relpath: bar.step()  # noqa: E731
    if todo:
        from pydrake.common.yaml import yaml_dump_typed
        text = yaml_dump_typed(scenario)
        if backend == "local":
            _run_local(todo, text, str(out), workers, on_done)
        else:
            _run_ray(todo, text, str(out), workers, on_done, ray_address)
    return write_manifest(scenario, out, items)


def write_manifest(scenario, out: Path, items) -> dict:
    rows = []
    for it in items:
        path = out / it.relpath
        d = load_scan(path)
        rows.append(dict(file=it.relpath, object=it.name, label=it.label,
                         grasp_index=it.grasp_index, grasp_seed=it.grasp_seed,
                         noise_seed=it.noise_seed, protocol_digest=d["protocol_digest"],
                         complete=d["complete"], sha256=file_sha256(path)))
    manifest = dict(description=scenario.description, seed=scenario.seed,
                    protocol_digest=scenario.protocol.digest(), scans=rows)
    fd, tmp = tempfile.mkstemp(prefix=".manifest.", suffix=".tmp", dir=out)
    with os.fdopen(fd, "w") as f:
        json.dump(manifest, f, indent=1)
    os.replace(tmp, out / MANIFEST)
    return manifest


def load_dataset(path) -> list[dict]:
    """The scans of a collected dataset folder (via its manifest), each a load_scan dict with
    the manifest row under ``"manifest"``. A folder that is not a whole dataset raises
    ScanFileError naming it and what is missing."""
    path = Path(path)
    if not path.is_dir():
        raise ScanFileError(f"{path}: no such dataset folder (make one with `kiip collect "
                            "SCENARIO --out FOLDER`)")
    try:
        manifest = json.loads((path / MANIFEST).read_text())
        rows = manifest["scans"]
        files = [row["file"] for row in rows]
    except FileNotFoundError:
        raise ScanFileError(f"{path}: not a kiip dataset folder (no {MANIFEST}: an interrupted "
                            "`kiip collect` writes it when re-run to the end)") from None
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ScanFileError(f"{path / MANIFEST}: not a readable dataset manifest "
                            f"({type(e).__name__}: {e})") from None
    scans = []
    for row, rel in zip(rows, files):
        d = load_scan(path / rel)
        d["manifest"] = row
        scans.append(d)
    return scans
