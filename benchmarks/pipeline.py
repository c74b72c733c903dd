"""Benchmark of the KIIP perception pipeline, per pose and per scan.

    python -m benchmarks.pipeline [--poses N] [--repeats R]

Part 1 times, for each of the protocol's wrist poses, the steps "10 frames 640x480 -> per-pixel
median of the valid samples -> point cloud -> gripper frame -> crop -> voxel counts" for:

* ours: the project's code path (CropWindow.window for the ROI, DepthMedianFilter's ROI
  rounding and median_of_valid on the ROI crops, the window-sized ImageDepth32F the filter
  publishes, DepthWindowToPointCloud evaluated on a context with that window and its ROI fixed,
  GripperFrameCropper.crop_points, voxel_counts). The system instances are the ones of the scan
  Diagram.
* an Open3D reference: the same steps as an Open3D user would write them (numpy median of the
  valid samples over the full frame, PointCloud.create_from_depth_image straight into G, an
  AxisAlignedBoundingBox crop, OrientedBoundingBox gripper removal, numpy voxel counts), and
  the same given our ROI window, and given our ROI window and our median (so that the cloud,
  crop and binning steps compare on their own);
* a memory-bandwidth floor: one pass (np.add.reduce) over the (10, 480, 640) float32 stack.

All implementations get the same 10 real frames per pose, rendered once up front by the sim
station (noise on) at the pose's joint positions; rendering is not timed. Each pose is timed
``--repeats`` times, implementations interleaved; a pose's time is the median of its repeats.
The outputs of ours and of the Open3D reference are compared voxel by voxel.

Part 2 times ``run_scan`` of whole 20-pose scans (grasp seeds 0..R-1, noise on) and splits the
wall time of one more scan by where it goes, with cProfile.

Progress goes to stderr; the report to stdout (benchmarks/results/pipeline.txt is one run's).
"""

import argparse
import cProfile
import gc
import importlib.metadata
import os
import platform
import pstats
import sys
import time

import numpy as np
from pydrake.systems.sensors import ImageDepth32F

from kiip_drake import station as ports
from kiip_drake.objects import parse_object_spec
from kiip_drake.protocol import KiipProtocol
from kiip_drake.robot import CAMERA_FRAME, GRIPPER_FRAME, HsrKinematics
from kiip_drake.scan import build_sim_scan, run_scan
from kiip_drake.systems.depth_median_filter import median_of_valid
from kiip_drake.systems.voxel_accumulator import voxel_counts

OBJECT = "box:0.05,0.03,0.07"
FRAME_GRASP_SEED = 3
FPS = 30.0
TARGET_POSE_MS = 2.0       # issue 14 (was 10 ms, issue 2)
TARGET_SCAN_S = 5.0


def log(msg):
    print(f"[pipeline] {msg}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------
# Frames


def capture_frames(scan, num_poses):
    """[(q (8,), frames (F, h, w) float32)] for the first ``num_poses`` wrist poses: the station's
    head.depth_image_32f (noise on) with the kinematic driver's state set to the pose."""
    st = scan.station
    root = scan.systems.diagram.CreateDefaultContext()
    driver_ctx = st.driver.GetMyMutableContextFromRoot(root)
    station_ctx = st.diagram.GetMyContextFromRoot(root)
    sensor_ctx = st.sensor.GetMyContextFromRoot(root)
    port = st.diagram.GetOutputPort(ports.DEPTH_IMAGE)
    nf = scan.protocol.frames_per_pose
    out, render_s, noise_s = [], [], []
    for i, row in enumerate(scan.body_targets[:num_poses]):
        q = np.r_[row, scan.grasp.hand_motor_rad]
        frames = []
        for k in range(nf):
            # Successive frame indices, distinct per pose (the noise is keyed on round(t * 30)).
            t = (i * nf + k) / FPS
            root.SetTime(t)
            driver_ctx.get_mutable_discrete_state(0).SetFromVector(np.r_[q, np.zeros(8), t])
            t0 = time.perf_counter()
            st.sensor.depth_image_32F_output_port().Eval(sensor_ctx)   # render (then cached)
            t1 = time.perf_counter()
            image = port.Eval(station_ctx)                             # + depth noise
            t2 = time.perf_counter()
            render_s.append(t1 - t0)
            noise_s.append(t2 - t1)
            frames.append(np.array(image.data[:, :, 0], np.float32))
        out.append((q, np.stack(frames)))
    return out, np.array(render_s), np.array(noise_s)


class DeepcopyTimer:
    """Times the outermost copy.deepcopy calls while active (pydrake clones an AbstractValue
    holding a Python object with copy.deepcopy), by the copied object's type."""

    def __enter__(self):
        import copy
        self._copy, self._orig = copy, copy.deepcopy
        self.seconds, self.calls, self._depth = {}, {}, 0
        orig = self._orig

        def timed(x, memo=None, _nil=[]):
            if self._depth:
                return orig(x, memo)
            self._depth += 1
            t0 = time.perf_counter()
            try:
                return orig(x, memo)
            finally:
                name = type(x).__name__
                self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
                self.calls[name] = self.calls.get(name, 0) + 1
                self._depth -= 1
        copy.deepcopy = timed
        return self

    def __exit__(self, *exc):
        self._copy.deepcopy = self._orig


# ----------------------------------------------------------------------------------------------
# The three implementations. Each returns (counts (n, n, n), points kept (M, 3) in G) and
# appends per-stage
# times (s) to ``stages``.


class Ours:
    """The project's code path, on the scan Diagram's own system instances."""

    STAGES = ("ROI + median + window image", "DepthWindowToPointCloud", "crop_points",
              "voxel_counts")

    def __init__(self, scan):
        s = scan.systems
        p = scan.protocol
        info = scan.station.camera_info
        self.w, self.h = info.width(), info.height()
        self.crop_window = s.crop_window
        self.median_filter = s.median_filter
        self.median_ctx = s.median_filter.CreateDefaultContext()
        self.to_cloud = s.to_cloud
        self.cloud_ctx = s.to_cloud.CreateDefaultContext()
        self.cropper = s.cropper
        self.min_valid = p.min_valid_samples
        self.grid = (p.grid_origin_G, p.voxel_size_m, p.grid_size)

    def roi(self, q):
        """CropWindow.window(q), rounded to pixels exactly as DepthMedianFilter does it."""
        window = self.crop_window.window(q)
        if hasattr(self.median_filter, "_roi"):    # the filter's own rounding, when it has one
            self.median_filter.roi_input.FixValue(self.median_ctx, window)
            return self.median_filter._roi(self.median_ctx)
        u0, v0, u1, v1 = window
        u0, u1 = (int(np.clip(x, 0, self.w)) for x in (np.floor(u0), np.ceil(u1)))
        v0, v1 = (int(np.clip(x, 0, self.h)) for x in (np.floor(v0), np.ceil(v1)))
        return (u0, v0, max(u0, u1), max(v0, v1))

    def __call__(self, frames, q, stages):
        t0 = time.perf_counter()
        u0, v0, u1, v1 = self.roi(q)
        # DepthMedianFilter keeps a copy of each accepted frame's ROI, then takes the median.
        crops = [np.array(f[v0:v1, u0:u1], np.float32) for f in frames]
        median = median_of_valid(crops, self.min_valid)
        image = ImageDepth32F(u1 - u0, v1 - v0)    # as DepthMedianFilter._calc_depth_window
        image.mutable_data[:, :, 0] = median
        t1 = time.perf_counter()
        self.to_cloud.depth_input.FixValue(self.cloud_ctx, image)
        self.to_cloud.roi_input.FixValue(self.cloud_ctx, [u0, v0, u1, v1])
        xyz_C = self.to_cloud.point_cloud_output_port().Eval(self.cloud_ctx).xyzs()
        t2 = time.perf_counter()
        p_G = self.cropper.crop_points(xyz_C, q)
        t3 = time.perf_counter()
        counts = voxel_counts(p_G, *self.grid)
        t4 = time.perf_counter()
        stages.append((t1 - t0, t2 - t1, t3 - t2, t4 - t3))
        return counts, p_G


def masked_median_sort(x, min_valid):
    """Per-pixel median over axis 0 of the valid (finite, > 0) samples, NaN where fewer than
    ``min_valid``: sort with the invalid samples as NaN (sorted last), take the middle one(s)."""
    valid = np.isfinite(x) & (x > 0)
    k = valid.sum(axis=0)
    s = np.sort(np.where(valid, x, np.float32(np.nan)), axis=0)
    lo = np.maximum((k - 1) // 2, 0)[None]
    hi = np.maximum(k // 2, 0)[None]
    med = 0.5 * (np.take_along_axis(s, lo, 0)[0] + np.take_along_axis(s, hi, 0)[0])
    med[k < min_valid] = np.nan
    return np.ascontiguousarray(med, np.float32)


def masked_median_nanmedian(x, min_valid):
    """The same with the idiomatic one-liner, np.nanmedian."""
    valid = np.isfinite(x) & (x > 0)
    with np.errstate(all="ignore"), _quiet():
        med = np.nanmedian(np.where(valid, x, np.float32(np.nan)), axis=0)
    med[valid.sum(axis=0) < min_valid] = np.nan
    return np.ascontiguousarray(med, np.float32)


class _quiet:
    """Silences numpy's "All-NaN slice encountered" RuntimeWarning."""

    def __enter__(self):
        import warnings
        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        self._w.__exit__(*exc)


class Open3DReference:
    """The same steps written as an Open3D user would: Open3D for the cloud, crop and gripper
    removal; numpy for the temporal median (Open3D has none) and the voxel counts (Open3D's
    VoxelGrid holds occupancy, not counts). ``roi`` is None (full frame) or a callable q ->
    (u0, v0, u1, v1) window; the cloud is then made from the window alone (principal point
    shifted)."""

    STAGES = ("median (numpy)", "create_from_depth_image", "AABB crop + OBB gripper",
              "voxel counts (numpy)")

    def __init__(self, scan, o3d, *, roi=None, median=masked_median_sort):
        p = scan.protocol
        info = scan.station.camera_info
        self.o3d = o3d
        self.w, self.h = info.width(), info.height()
        self.fx, self.fy = info.focal_x(), info.focal_y()
        self.cx, self.cy = info.center_x(), info.center_y()
        self.kin = HsrKinematics()   # the reference's own forward kinematics ("its TF")
        self.roi = roi
        self.median = median
        self.min_valid = p.min_valid_samples
        self.margin = p.gripper_margin_m
        self.aabb = o3d.geometry.AxisAlignedBoundingBox(p.crop_min_G, p.crop_max_G)
        self.origin, self.voxel, self.n = p.grid_origin_G, p.voxel_size_m, p.grid_size

    def cloud_G(self, frames, q, *, extrinsic=None, stages=None):
        o3d = self.o3d
        t0 = time.perf_counter()
        u0, v0, u1, v1 = (0, 0, self.w, self.h) if self.roi is None else self.roi(q)
        med = self.median(frames[:, v0:v1, u0:u1], self.min_valid)
        t1 = time.perf_counter()
        self.kin.set_measured(q)
        if extrinsic is None:
            # Open3D's extrinsic maps world coordinates to camera coordinates, so for points in
            # G it is X_CG itself (p_C = X_CG p_G); the cloud comes out in G.
            extrinsic = self.kin.X_AB(CAMERA_FRAME, GRIPPER_FRAME).GetAsMatrix4()
        intrinsic = o3d.camera.PinholeCameraIntrinsic(
            u1 - u0, v1 - v0, self.fx, self.fy, self.cx - u0, self.cy - v0)
        pcd = o3d.geometry.PointCloud.create_from_depth_image(
            o3d.geometry.Image(med), intrinsic, extrinsic, depth_scale=1.0, depth_trunc=1e6)
        return pcd, (t0, t1)

    def __call__(self, frames, q, stages):
        o3d = self.o3d
        pcd, (t0, t1) = self.cloud_G(frames, q)
        t2 = time.perf_counter()
        pcd = pcd.crop(self.aabb)
        on_gripper = set()
        for X_GB, half in self.kin.gripper_boxes_G():
            box = o3d.geometry.OrientedBoundingBox(
                X_GB.translation(), X_GB.rotation().matrix(), 2.0 * (half + self.margin))
            on_gripper.update(box.get_point_indices_within_bounding_box(pcd.points))
        pcd = pcd.select_by_index(sorted(on_gripper), invert=True)
        t3 = time.perf_counter()
        pts = np.asarray(pcd.points)
        ijk = np.floor((pts - self.origin) / self.voxel).astype(np.int64)
        ijk = ijk[np.all((ijk >= 0) & (ijk < self.n), axis=1)]
        flat = (ijk[:, 0] * self.n + ijk[:, 1]) * self.n + ijk[:, 2]
        counts = np.bincount(flat, minlength=self.n ** 3).reshape((self.n,) * 3)
        t4 = time.perf_counter()
        stages.append((t1 - t0, t2 - t1, t3 - t2, t4 - t3))
        return counts, pts


class BandwidthFloor:
    STAGES = ("np.add.reduce over the stack",)

    def __call__(self, frames, q, stages):
        t0 = time.perf_counter()
        np.add.reduce(frames, axis=0)
        stages.append((time.perf_counter() - t0,))
        return None, None


# ----------------------------------------------------------------------------------------------
# Part 1


def time_poses(impls, poses, repeats):
    """{name: (P, R) seconds}, {name: (P, R, stages) seconds}, {name: [(counts, points)] per
    pose} (outputs of the first repeat). Implementations are interleaved, rotated each repeat."""
    names = list(impls)
    P = len(poses)
    times = {n: np.zeros((P, repeats)) for n in names}
    stages = {n: [[None] * repeats for _ in range(P)] for n in names}
    outputs = {n: [None] * P for n in names}
    gc.collect()
    gc.disable()
    try:
        for r in range(repeats):
            for i, (q, frames) in enumerate(poses):
                order = names[(r + i) % len(names):] + names[:(r + i) % len(names)]
                for n in order:
                    st = []
                    t0 = time.perf_counter()
                    out = impls[n](frames, q, st)
                    times[n][i, r] = time.perf_counter() - t0
                    stages[n][i][r] = st[0]
                    if r == 0:
                        outputs[n][i] = out
            log(f"  repeat {r + 1}/{repeats} done")
    finally:
        gc.enable()
    return times, {n: np.array(v) for n, v in stages.items()}, outputs


def pct(x, p):
    return float(np.percentile(x, p))


def jaccard(a, b):
    u = np.count_nonzero(a | b)
    return 1.0 if u == 0 else np.count_nonzero(a & b) / u


# ----------------------------------------------------------------------------------------------
# Part 2


CATEGORIES = ("rendering (VTK, C++)", "depth noise (numpy)", "perception systems",
              "sequencer + arm driver", "copy.deepcopy of Python abstract states",
              "Simulator / framework (C++)", "run_scan monitor")


def _own_category(key):
    filename, _, name = key
    f = filename.replace("\\", "/")
    if f.endswith("kiip_drake/station/depth_noise.py"):
        return "depth noise (numpy)"
    if any(f.endswith(f"kiip_drake/systems/{m}.py") for m in (
            "depth_median_filter", "crop_window", "depth_window_to_cloud",
            "gripper_frame_cropper", "voxel_accumulator",
            "classifier")):
        return "perception systems"
    if (f.endswith("kiip_drake/systems/wrist_sequencer.py")
            or f.endswith("kiip_drake/station/kinematic_driver.py")
            or f.endswith("kiip_drake/station/sim.py")):
        return "sequencer + arm driver"
    if f.endswith("kiip_drake/scan.py"):
        return "run_scan monitor"
    if f.endswith("/copy.py") or name == "<method '__deepcopy__' of 'numpy.ndarray' objects>":
        return "copy.deepcopy of Python abstract states"
    if filename == "~" and "AdvanceTo" in name:
        return "Simulator / framework (C++)"
    return None   # numpy, robot.py, builtins, ...: charged to whoever called them


def split_profile(stats: pstats.Stats) -> dict:
    """Seconds of profiled time per category. A function of a project module is charged to its
    module's category; any other function (numpy, pydrake bindings, robot.py kinematics) to its
    callers', edge by edge. The time of the pydrake Eval that DepthNoise makes of its input (the
    RgbdSensor's render) is "rendering"; Simulator.AdvanceTo's own time is the C++ framework."""
    raw = stats.stats
    mix_cache = {}

    def mix(key, depth=0):
        if key in mix_cache:
            return mix_cache[key]
        own = _own_category(key)
        if own is not None:
            m = {own: 1.0}
        elif depth > 50 or key not in raw or not raw[key][4]:
            m = {"Simulator / framework (C++)": 1.0}
        else:
            mix_cache[key] = {"Simulator / framework (C++)": 1.0}   # cycle guard
            callers = raw[key][4]
            total = sum(e[3] for e in callers.values()) or 1.0
            m = {}
            for caller, edge in callers.items():
                for c, w in mix(caller, depth + 1).items():
                    m[c] = m.get(c, 0.0) + w * edge[3] / total
        mix_cache[key] = m
        return m

    out = dict.fromkeys(CATEGORIES, 0.0)
    for key, (_, _, tt, _, callers) in raw.items():
        own = _own_category(key)
        if own is not None or not callers:
            out[own or "Simulator / framework (C++)"] += tt
            continue
        for caller, edge in callers.items():
            if (caller[2] == "_calc_depth_image" and caller[0].endswith("depth_noise.py")
                    and key[0] == "~" and "Eval" in key[2]):
                out["rendering (VTK, C++)"] += edge[2]
                continue
            for c, w in mix(caller).items():
                out[c] += w * edge[2]
    return out


# ----------------------------------------------------------------------------------------------


def machine_line():
    cpu = "unknown CPU"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = os.cpu_count()
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = cores

    def ver(pkg):
        try:
            return importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            return "?"
    load = "/".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    return (f"machine: {cpu}, {cores} cores ({usable} usable), load avg {load} at start | "
            f"Python {platform.python_version()}, numpy {np.__version__}, "
            f"open3d {ver('open3d')}, drake {ver('drake')}")


def table(rows, header, align, indent="   "):
    """Plain-text table; ``align`` is a string of 'l'/'r' per column."""
    cells = [header] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[j]) for r in cells) for j in range(len(header))]

    def fmt(r):
        return indent + "  ".join(c.ljust(w) if a == "l" else c.rjust(w)
                                  for c, w, a in zip(r, widths, align)).rstrip()
    lines = [fmt(header), indent + "  ".join("-" * w for w in widths)]
    lines += [fmt(r) for r in cells[1:]]
    return "\n".join(lines)


def main(argv=None):
    protocol = KiipProtocol()
    ap = argparse.ArgumentParser(prog="python -m benchmarks.pipeline", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--poses", type=int, default=protocol.num_poses,
                    help="wrist poses timed in part 1, the protocol's first N (default: all "
                         f"{protocol.num_poses}); the whole scans always use all of them")
    ap.add_argument("--repeats", type=int, default=5,
                    help="timed repeats per pose in part 1, and whole scans in part 2 (grasp "
                         "seeds 0..R-1) (default 5)")
    args = ap.parse_args(argv)
    if not 1 <= args.poses <= protocol.num_poses:
        ap.error(f"--poses must be in [1, {protocol.num_poses}]")
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    try:
        import open3d as o3d
    except ImportError as e:
        sys.exit(f"cannot import open3d ({e}); on Debian the wheel needs libusb-1.0-0 "
                 "(apt-get install libusb-1.0-0)")

    out = []

    def emit(s=""):
        out.append(s)
        print(s, flush=True)

    run0 = time.perf_counter()
    emit(f"KIIP pipeline benchmark  (python -m benchmarks.pipeline --poses {args.poses} "
         f"--repeats {args.repeats}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})")
    emit(machine_line())
    emit()

    # ---- frames ------------------------------------------------------------------------------
    log(f"phase 1/4: building the scan of {OBJECT} (grasp seed {FRAME_GRASP_SEED}) and "
        f"rendering {args.poses} x {protocol.frames_per_pose} frames")
    t = time.perf_counter()
    scan = build_sim_scan(object_model=parse_object_spec(OBJECT), grasp_seed=FRAME_GRASP_SEED)
    poses, render_s, noise_s = capture_frames(scan, args.poses)
    log(f"  {len(poses)} poses rendered in {time.perf_counter() - t:.1f} s")
    p = scan.protocol
    n_px = poses[0][1].shape[1] * poses[0][1].shape[2]

    # ---- per-pose timing ----------------------------------------------------------------------
    ours = Ours(scan)
    impls = {
        "ours": ours,
        "Open3D reference": Open3DReference(scan, o3d),
        "Open3D reference + our ROI": Open3DReference(scan, o3d, roi=ours.roi),
        "Open3D ref. + our ROI + our median": Open3DReference(scan, o3d, roi=ours.roi,
                                                              median=median_of_valid),
        "memory-bandwidth floor": BandwidthFloor(),
    }
    log(f"phase 2/4: timing {len(poses)} poses x {args.repeats} repeats x {len(impls)} "
        "implementations")
    times, stages, outputs = time_poses(impls, poses, args.repeats)
    log("  np.nanmedian variant of the reference (1 repeat per pose)")
    nanmed = {"Open3D ref., np.nanmedian": Open3DReference(scan, o3d,
                                                            median=masked_median_nanmedian)}
    t_nm, st_nm, out_nm = time_poses(nanmed, poses, 1)
    times.update(t_nm)
    stages.update(st_nm)
    outputs.update(out_nm)

    per_pose = {n: np.median(v, axis=1) * 1e3 for n, v in times.items()}   # ms, per pose
    ref = per_pose["Open3D reference"]
    emit(f"1. Per-pose processing, {len(poses)} wrist poses of {OBJECT} (grasp seed "
         f"{FRAME_GRASP_SEED}, noise on), {p.frames_per_pose} frames 640x480 each")
    emit("   10 frames -> median of valid samples -> cloud -> gripper frame -> crop -> voxel "
         "counts; rendering not timed.")
    emit(f"   A pose's time is the median of {args.repeats} repeat(s) (the nanmedian row: 1); "
         "the columns are over the poses.")
    emit()
    rows = []
    for n in times:
        v = per_pose[n]
        speed = f"{np.median(ref) / np.median(v):.2f}x"
        rows.append([n, f"{np.median(v):.2f}", f"{pct(v, 90):.2f}", f"{v.min():.2f}",
                     f"{v.max():.2f}", speed])
    emit(table(rows, ["implementation", "median ms", "p90 ms", "min ms", "max ms",
                      "Open3D ref / this"], "lrrrrr"))
    emit()
    med_ours = float(np.median(per_pose["ours"]))
    med_ref = float(np.median(ref))
    per_pose_speedup = ref / per_pose["ours"]
    emit(f"   speed-up of ours over the Open3D reference: {med_ref / med_ours:.1f}x on the "
         f"medians (per pose: {per_pose_speedup.min():.1f}x..{per_pose_speedup.max():.1f}x); "
         f"over the reference given our ROI: "
         f"{np.median(per_pose['Open3D reference + our ROI']) / med_ours:.2f}x")
    ok1 = med_ours <= TARGET_POSE_MS
    ok2 = bool(np.all(per_pose["ours"] < ref))
    emit(f"   target per-pose median <= {TARGET_POSE_MS:.0f} ms: "
         f"{'MET' if ok1 else 'NOT MET'} ({med_ours:.2f} ms; p90 "
         f"{pct(per_pose['ours'], 90):.2f} ms)")
    emit(f"   target faster than the Open3D reference: {'MET' if ok2 else 'NOT MET'} "
         f"(on {int(np.sum(per_pose['ours'] < ref))}/{len(ref)} poses)")
    for name in ("Open3D reference + our ROI", "Open3D ref. + our ROI + our median"):
        other = per_pose[name]
        emit(f"   target faster than the {name}: "
             f"{'MET' if np.median(per_pose['ours']) < np.median(other) else 'NOT MET'} "
             f"({med_ours:.2f} against {np.median(other):.2f} ms on the medians; faster on "
             f"{int(np.sum(per_pose['ours'] < other))}/{len(other)} poses)")
    emit()

    # stage split
    emit("   Where a pose's time goes (median over poses of each stage, ms):")
    srows = []
    for n, impl in list(impls.items())[:4] + [("Open3D ref., np.nanmedian",
                                               nanmed["Open3D ref., np.nanmedian"])]:
        st = np.median(stages[n], axis=1) * 1e3      # (P, stages)
        med_st = np.median(st, axis=0)
        srows.append([n] + [f"{s}: {m:.2f}" for s, m in zip(impl.STAGES, med_st)])
    width = max(len(r[0]) for r in srows)
    for r in srows:
        emit(f"   {r[0].ljust(width)}  " + " | ".join(r[1:]))
    emit()

    # ---- agreement ----------------------------------------------------------------------------
    emit("   Agreement of the outputs, per pose (occupied = voxel with >= "
         f"{p.occupancy_min_points} points; J = Jaccard of the occupied sets vs ours):")
    arows = []
    sums = {n: 0 for n in ("ours", "Open3D reference", "Open3D reference + our ROI")}
    js, dmax = [], []
    wrist = p.wrist_poses()
    for i, (q, frames) in enumerate(poses):
        u0, v0, u1, v1 = ours.roi(q)
        c_o, n_o = outputs["ours"][i]
        c_r, n_r = outputs["Open3D reference"][i]
        c_rr, n_rr = outputs["Open3D reference + our ROI"][i]
        for n, c in (("ours", c_o), ("Open3D reference", c_r),
                     ("Open3D reference + our ROI", c_rr)):
            sums[n] = sums[n] + c
        occ = [c >= p.occupancy_min_points for c in (c_o, c_r, c_rr)]
        j, jr = jaccard(occ[0], occ[1]), jaccard(occ[0], occ[2])
        js.append(min(j, jr))
        d = int(np.abs(c_o.astype(np.int64) - c_r).sum())
        # Both keep the points in pixel order (row by row), so the clouds compare point by point.
        dmax.append(float(np.abs(n_o - n_r).max(initial=0.0)) if n_o.shape == n_r.shape
                    else np.inf)
        n_o, n_r, n_rr = len(n_o), len(n_r), len(n_rr)
        arows.append([i, f"{np.degrees(wrist[i, 0]):.0f}", f"{np.degrees(wrist[i, 1]):.0f}",
                      f"{u1 - u0}x{v1 - v0}", f"{100.0 * (u1 - u0) * (v1 - v0) / n_px:.1f}",
                      n_o, n_r, n_rr, int(occ[0].sum()), int(occ[1].sum()), int(occ[2].sum()),
                      f"{j:.3f}", f"{jr:.3f}", d])
    emit(table(arows, ["pose", "roll", "pitch", "ROI px", "ROI %", "pts ours", "pts o3d",
                       "pts o3d+ROI", "occ ours", "occ o3d", "occ o3d+ROI", "J o3d",
                       "J o3d+ROI", "sum|dcount|"], "r" * 14))
    occ_sum = {n: c >= p.occupancy_min_points for n, c in sums.items()}
    emit(f"   summed over the {len(poses)} views: occupied ours {int(occ_sum['ours'].sum())}, "
         f"Open3D reference {int(occ_sum['Open3D reference'].sum())} (J "
         f"{jaccard(occ_sum['ours'], occ_sum['Open3D reference']):.4f}), Open3D + our ROI "
         f"{int(occ_sum['Open3D reference + our ROI'].sum())} (J "
         f"{jaccard(occ_sum['ours'], occ_sum['Open3D reference + our ROI']):.4f})")
    emit("   largest coordinate difference between the kept points of ours and of the Open3D "
         "reference (same pixels, same order): "
         + (f"{max(dmax) * 1e6:.3f} um" if np.isfinite(max(dmax)) else
            "the point sets differ in size on some pose"))
    if min(js) < 0.9:
        emit(f"   !! the implementations DISAGREE on some pose (lowest J {min(js):.3f})")
    # Extrinsic convention check: the brief's "X_CG's inverse" vs X_CG.
    ref_impl = impls["Open3D reference"]
    q0, f0 = poses[0]
    ref_impl.kin.set_measured(q0)
    X_GC = ref_impl.kin.X_AB(GRIPPER_FRAME, CAMERA_FRAME).GetAsMatrix4()
    pcd_inv, _ = ref_impl.cloud_G(f0, q0, extrinsic=X_GC)
    n_inv = len(pcd_inv.crop(ref_impl.aabb).points)
    n_fwd = len(ref_impl.cloud_G(f0, q0)[0].crop(ref_impl.aabb).points)
    emit(f"   extrinsic check, pose 0: points in the crop box with extrinsic = X_CG: {n_fwd}; "
         f"with X_CG^-1 = X_GC: {n_inv}")
    nm_same = all(np.array_equal(a[0], b[0]) for a, b in
                  zip(outputs["Open3D reference"], outputs["Open3D ref., np.nanmedian"]))
    emit()
    emit("   Notes:")
    emit("   - Open3D has no temporal (multi-frame) median: the references take the per-pixel "
         "median of the valid")
    emit("     samples in numpy (sort with invalid samples as NaN, the middle one(s) of the "
         f"k valid; NaN when k < {p.min_valid_samples}).")
    emit("     The np.nanmedian row does the same with the idiomatic one-liner (same output: "
         f"{'yes' if nm_same else 'NO'}); it is")
    emit("     slow because for a short axis numpy falls back to a masked-array median.")
    emit("   - Open3D's VoxelGrid has occupancy but not counts: the references count points per "
         "voxel with numpy (floor + bincount).")
    emit("   - Open3D cloud: create_from_depth_image with the pinhole intrinsics (640x480, "
         "fx=fy=554.4, cx=319.5, cy=239.5),")
    emit("     depth_scale=1, depth_trunc=1e6, extrinsic = X_CG (Open3D's extrinsic maps world "
         "to camera; here world = G),")
    emit("     AxisAlignedBoundingBox crop (closed box; ours is half-open), one "
         "OrientedBoundingBox per gripper box of")
    emit(f"     HsrKinematics.gripper_boxes_G() grown by gripper_margin_m = "
         f"{p.gripper_margin_m} m. '+ our ROI': the same on the ROI window (cx, cy shifted).")
    emit("   - ours: the ROI crop copies are counted here; in the Diagram they are taken frame by "
         "frame during capture.")
    emit("   - The floor is one np.add.reduce over the (10, 480, 640) float32 stack: the least "
         "any full-frame method must do.")
    emit()

    # ---- whole scans --------------------------------------------------------------------------
    log(f"phase 3/4: {args.repeats} whole scan(s) of {OBJECT} (grasp seeds 0..{args.repeats - 1})")
    srows = []
    walls, ratios = [], []
    for seed in range(args.repeats):
        t = time.perf_counter()
        sc = build_sim_scan(object_model=parse_object_spec(OBJECT), grasp_seed=seed)
        build = time.perf_counter() - t
        r = run_scan(sc)
        walls.append(r.wall_time_s)
        ratios.append(r.wall_time_s / r.sim_time_s)
        srows.append([seed, f"{build:.2f}", f"{r.wall_time_s:.2f}", f"{r.sim_time_s:.2f}",
                      f"{r.wall_time_s / r.sim_time_s:.3f}", f"{r.sim_time_s / r.wall_time_s:.1f}",
                      "yes" if r.complete else "NO: " + "; ".join(r.faults),
                      int(r.occupancy.sum()), int(r.frames_rejected.sum())])
        log(f"  seed {seed}: wall {r.wall_time_s:.2f} s, sim {r.sim_time_s:.2f} s")
    emit(f"2. Whole scans: run_scan of a {p.num_poses}-pose scan of {OBJECT}, noise on "
         "(wall = Simulator.AdvanceTo; build = build_sim_scan, not in wall)")
    emit()
    emit(table(srows, ["grasp seed", "build s", "wall s", "sim robot s", "wall/sim",
                       "sim/wall", "complete", "occupied", "frames rejected"], "rrrrrrlrr"))
    emit()
    emit(f"   wall per scan: median {np.median(walls):.2f} s, max {max(walls):.2f} s; "
         f"wall/sim median {np.median(ratios):.3f} (the simulated robot runs "
         f"{1 / np.median(ratios):.1f}x faster than real time)")
    emit(f"   target <= {TARGET_SCAN_S:.0f} s wall per scan: "
         f"{'MET' if max(walls) <= TARGET_SCAN_S else 'NOT MET'}")
    emit()

    # ---- where a scan's time goes -------------------------------------------------------------
    log("phase 4/4: one more scan (grasp seed 0) under cProfile, one with copy.deepcopy timed")
    sc = build_sim_scan(object_model=parse_object_spec(OBJECT), grasp_seed=0)
    prof = cProfile.Profile()
    t = time.perf_counter()
    prof.runcall(run_scan, sc)
    prof_wall = time.perf_counter() - t
    split = split_profile(pstats.Stats(prof))
    total = sum(split.values())
    sc = build_sim_scan(object_model=parse_object_spec(OBJECT), grasp_seed=0)
    with DeepcopyTimer() as dct:
        r_dc = run_scan(sc)
    emit(f"   Where a scan's wall time goes: cProfile of one scan (grasp seed 0), "
         f"{prof_wall:.2f} s profiled vs {np.median(walls):.2f} s median unprofiled;")
    emit("   the profiler's overhead inflates the Python-heavy rows, so read the shares as rough.")
    emit()
    prow = [[k, f"{v:.2f}", f"{100 * v / total:.0f}%"] for k, v in split.items()]
    emit(table(prow, ["part (profiled)", "s", "share"], "lrr"))
    emit()
    emit("   rendering = the C++ time of DepthNoise's Eval of its input (RgbdSensor + VTK); depth "
         "noise = depth_noise.py and the numpy")
    emit("   it calls; perception = the median filter, crop window, "
         "DepthWindowToPointCloud, cropper and accumulator;")
    emit("   numpy and kinematics time is charged to its caller; copy.deepcopy = pydrake cloning "
         "the Python objects held as")
    emit("   abstract state (it deep-copies a system's state around each of its unrestricted "
         "update events).")
    frames_per_scan = p.num_poses * p.frames_per_pose
    # The station renders once per pose (the arm stands still while its frames are taken;
    # SimStationConfig.render_every_frame) and draws every frame's noise from that render.
    renders_per_scan = p.num_poses
    emit()
    emit("   Without the profiler:")
    emit(f"   - render {np.median(render_s) * 1e3:.2f} ms per render and depth noise "
         f"{np.median(noise_s) * 1e3:.2f} ms per frame (medians over the {len(render_s)} frames "
         f"of part 1), x {renders_per_scan} renders")
    emit(f"     (one per pose) and {frames_per_scan} frames per scan = "
         f"{np.median(render_s) * renders_per_scan:.2f} s + "
         f"{np.median(noise_s) * frames_per_scan:.2f} s")
    dc_total = sum(dct.seconds.values())
    by_type = ", ".join(f"{k} {v:.2f} s ({dct.calls[k]} copies)" for k, v in
                        sorted(dct.seconds.items(), key=lambda kv: -kv[1]) if v >= 0.005)
    emit(f"   - copy.deepcopy of abstract states in one scan (grasp seed 0, wall "
         f"{r_dc.wall_time_s:.2f} s with the timer): {dc_total:.2f} s")
    emit(f"     ({by_type})")
    wall_med = float(np.median(walls))
    rest = (wall_med - np.median(render_s) * renders_per_scan
            - np.median(noise_s) * frames_per_scan - dc_total)
    emit(f"   - which leaves {rest:.2f} s of the median {wall_med:.2f} s scan wall for the "
         "perception events, sequencer, arm driver and framework")
    emit()
    load = "/".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    emit(f"total benchmark wall time {time.perf_counter() - run0:.0f} s; load avg {load} at the "
         f"end ({os.cpu_count()} cores: other processes' load inflates the times)")
    return out


if __name__ == "__main__":
    main()
