"""Where the release over a bin holds the object: the robot's own pile grids, each held as the
pile planner's release holds it over the bin of its predicted label.

    python -m benchmarks.placement [--banks data/pile_scans/lego_clutter ...] [--out -]

For every labelled grid of the banks (learning/pile_bank.py; by default the two shipped ones),
``task.motion_plan.place_poses`` is solved twice: without the grid (the pads over the bin's
centre, any closing direction: the release before session 25) and with it (the footprint
centred, the wrist turned for room, the release raised to keep the gripper off the walls).
Printed, per true label and in all: how many releases hold some of the object's voxels beyond
the bin's inner walls (over a wall or the next bin), how far at most; how far the gripper's
collision boxes reach into a wall (hand closed as at the grasp, half open, open: the boxes on a
3 mm lattice against ``pile.scene.bin_boxes``); how many releases were turned, moved or raised.
The hand angle is 0.12 rad for all (a typical grasp's). The table goes to stdout and ``--out``
(default benchmarks/results/placement.txt).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BANKS = [ROOT / "data" / "pile_scans" / "lego_clutter",
         ROOT / "data" / "pile_scans" / "lego_clutter_200_209"]
HAND_RAD = 0.12


def releases(banks, scenario_path):
    """Per grid: (true label, Placement without the grid, Placement with it, held_G, bin)."""
    from kiip_drake.learning.pile_bank import load_pile_scans
    from kiip_drake.motion import HsrIk
    from kiip_drake.pile.grasp_config import pad_center_G
    from kiip_drake.robot import HsrKinematics
    from kiip_drake.scan_pose import scan_start_q
    from kiip_drake.scenario import load_scenario
    from kiip_drake.task.motion_plan import occupied_points_G, place_poses

    sc = load_scenario(scenario_path)
    kin, ik = HsrKinematics(), HsrIk(HsrKinematics())
    q0, _ = scan_start_q(sc.protocol, kin, 0.5)
    point_G = pad_center_G(kin, HAND_RAD)
    labels = {b.label for b in sc.pile.bins}
    out = []
    for bank in banks:
        for d in load_pile_scans(bank):
            if d["predicted"] not in labels or not np.any(d["occupancy"]):
                continue
            b = sc.pile.bin_for(d["predicted"])
            held = occupied_points_G(sc.protocol, d["occupancy"])
            out.append((d["true_label"], place_poses(ik, sc.pile, b, point_G, q0, HAND_RAD),
                        place_poses(ik, sc.pile, b, point_G, q0, HAND_RAD, held_G=held),
                        held, b))
    return ik, sc.pile, out


def beyond_walls_m(ik, q, held_G, b) -> float:
    """How far the held voxels reach past the bin's inner walls (x, y), m; <= 0: inside."""
    p = ik.X_WG(q).multiply(held_G.T).T[:, :2]
    return float(np.max(np.abs(p - np.asarray(b.center_m)) - np.asarray(b.inner_size_m) / 2))


def table(ik, pile, rows) -> str:
    from kiip_drake.task.motion_plan import gripper_wall_depth, wall_boxes

    walls = wall_boxes(pile)
    hands = (HAND_RAD, 0.5 * (HAND_RAD + 1.0), 1.0)
    labels = sorted({r[0] for r in rows})
    stats = {}
    for lab, old, new, held, b in rows:
        s = stats.setdefault(lab, [])
        s.append([beyond_walls_m(ik, old.release, held, b),
                  beyond_walls_m(ik, new.release, held, b)]
                 + [gripper_wall_depth(ik, pl.release, (h,), walls)
                    for pl in (old, new) for h in hands]
                 + [new.turned, np.hypot(*new.shift_m) > 0, new.raised_m])
    lines = ["| label | grids | beyond the walls, before | with the grid | max beyond before / "
             "with, mm | gripper in a wall before (closed / half / open), max mm | with the grid "
             "| turned | moved | raised (mean of raised, mm) |", "|" + "---|" * 10]

    def row(name, a):
        a = np.asarray(a, float)
        raised = a[:, 10][a[:, 10] > 0]
        return (f"| {name} | {len(a)} | {np.mean(a[:, 0] > 0):.0%} | {np.mean(a[:, 1] > 0):.0%} "
                f"| {max(a[:, 0].max(), 0) * 1e3:.1f} / {max(a[:, 1].max(), 0) * 1e3:.1f} | "
                + " / ".join(f"{a[:, k].max() * 1e3:.1f}" for k in (2, 3, 4)) + " | "
                + " / ".join(f"{a[:, k].max() * 1e3:.1f}" for k in (5, 6, 7))
                + f" | {np.mean(a[:, 8]):.0%} | {np.mean(a[:, 9]):.0%} "
                f"| {np.mean(a[:, 10] > 0):.0%} "
                f"({raised.mean() * 1e3 if len(raised) else 0:.1f}) |")

    lines += [row(lab, stats[lab]) for lab in labels]
    lines.append(row("all", [x for lab in labels for x in stats[lab]]))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--banks", nargs="+", type=Path, default=BANKS)
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "lego_clutter.yaml")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "placement.txt"),
                    help="the table's file ('-': stdout only)")
    args = ap.parse_args(argv)
    for bank in args.banks:
        if not bank.is_dir():
            ap.error(f"--banks: {bank} is not a folder")
    t0 = time.perf_counter()
    ik, pile, rows = releases(args.banks, args.scenario)
    names = ", ".join(str(b.relative_to(ROOT)) if b.is_relative_to(ROOT) else str(b)
                      for b in args.banks)
    text = (f"# python -m benchmarks.placement: {len(rows)} pile grids of {names}"
            f", each held as the release over its predicted label's bin holds it "
            f"(hand {HAND_RAD} rad), {time.perf_counter() - t0:.0f} s\n\n" + table(ik, pile, rows)
            + "\n")
    sys.stdout.write(text)
    if args.out != "-":
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
