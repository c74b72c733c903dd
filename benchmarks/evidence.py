"""The evidence behind the pile planner's thresholds, read from pile benchmark reports.

    python -m benchmarks.evidence benchmarks/results/reports/*.json.gz
    python -m benchmarks.evidence /tmp/run.json --out -

Reads episode reports (``python -m benchmarks.pile --json``'s files: a list of
``EpisodeResult.to_json()`` documents, plain or gzipped) and prints six tables, each joining the
robot's measurements with the simulator's truth in the same reports:

- **answers**: the classifier's final answer per object by confidence band, and how many were
  right (``regrasp_below_confidence`` in scenarios/lego_clutter.yaml);
- **re-grasps**: the first scan's answer and the second's, each right or not;
- **placement checks**: the new voxels the look after a drop saw in the aimed bin, and whether
  the object really lay in that bin at the end (``decisions.CONFIDENT_BIN_VOXELS``);
- **lift slips**: how much further the fingers closed while lifting, and whether the object
  then fell out during its scan (``decisions.SLIP_RAD``; first lifts only, not re-grips);
- **lifts after a re-grip**: the same for the lift after the re-grip, of objects that went on
  to their scan, and how many re-grips slipped again and were set down for another grasp (a
  rule measured in session 16, REGRIP_SLIP_RAD 0.03, and not kept: only its run's reports
  have such attempts);
- **scan creep**: how far the fingers closed during a scan (the largest drop of the hand's
  angle from its first sample, ``Attempt.scan_hand_rad``, up to the sample where they closed on
  nothing: more than FALL_STEP_RAD in one sample), and whether the object fell out during that
  scan; for those that fell, how far it had closed 1 s before (the warning a slip detector
  would have had). Reports from before session 14 have no hand samples;
- **falls during the scan**: at which pose the held object fell out (the views it had
  integrated: none on the way in or at the first pose, the roll poses, the pitch poses, which
  hold it furthest out over the table's far edge) and where it lay at the end. The rows assume
  the default protocol's 13 roll poses (ROLL_POSES; other reports land in the wrong rows), and
  a drop is confirmed a little after the hand empties (decisions.DROP_CONFIRM_S, 0.2 s), so a
  fall just before a view may be counted one pose late.

Reports of one seed made at different commits repeat the same physical events (the same pick
at the same time, to the millisecond); each is counted once: an answer by (seed, object,
label, confidence to 4 places), a placement check by (seed, event), a lift by (seed, grasp,
hand angles). This is approximate both ways: the same placement seen at two commits a few
ms apart counts twice, and two runs' answers of 1.0000 on one object count once.
The report goes to stdout and ``--out`` (default benchmarks/results/evidence.txt).
"""

from __future__ import annotations

import argparse
import gzip
import json
import re
from pathlib import Path

from benchmarks._report import write_report

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "evidence.txt"

CONFIDENCE_BANDS = (0.0, 0.5, 0.8, 0.9, 0.95, 0.99, 1.0001)
VOXEL_BANDS = (0, 6, 20, 30, 60, 10 ** 9)
SLIP_BANDS = (-1.0, 0.01, 0.02, 0.04, 0.08, 10.0)
REGRIP_SLIP_BANDS = (-1.0, 0.01, 0.02, 0.03, 0.04, 0.08, 10.0)
CREEP_BANDS = (-1.0, 0.002, 0.005, 0.01, 0.02, 10.0)
# A hand sample this much below the one before it: the fingers closing on nothing (a fall
# closes them from about 0.05 to -0.8 rad within a sample; the largest step of a held object
# in the hand-run traces was 0.047 rad over 0.7 s).
FALL_STEP_RAD = 0.1
SAMPLES_PER_S = 4                    # task.memory.SCAN_HAND_SAMPLE_S = 0.25 s
# The default protocol's roll poses (kiip_drake.protocol.ProtocolConfig.roll_count); the pitch
# poses come after them. A fall with k views happened on the way to or at pose k.
ROLL_POSES = 13
FALL_VIEWS = ((0, 0, "0 (first pose)"), (1, ROLL_POSES - 1, f"1-{ROLL_POSES - 1} (roll)"),
              (ROLL_POSES, 10 ** 6, f">= {ROLL_POSES} (pitch)"))

_LIFTED = re.compile(r"attempt (\d+): lifted")
_ATTEMPT = re.compile(r"attempt (\d+): grasp ")
_FELL = re.compile(r"object dropped during the scan \(hand at [-\d.]+ rad, (\d+) views")
_PLACED = re.compile(r"placement checked: (\d+) new voxels seen in bin '([^']+)'")
_REGRASP = re.compile(r"re-grasp of attempt (\d+): this scan '([^']*)' ([\d.]+)[^,]*, before "
                      r"(?:'([^']*)' ([\d.]+)|not used)")


def load_reports(paths) -> list[dict]:
    """The episode documents of these files (a list of documents each; .gz: gzipped)."""
    docs = []
    for p in map(Path, paths):
        raw = gzip.decompress(p.read_bytes()) if p.suffix == ".gz" else p.read_bytes()
        try:
            d = json.loads(raw)
        except json.JSONDecodeError as e:
            raise ValueError(f"{p}: not a JSON report ({e})") from None
        if not isinstance(d, list) or not all(isinstance(e, dict) and REPORT_KEYS <= set(e)
                                              for e in d):
            raise ValueError(f"{p}: expected a list of episode reports (benchmarks.pile "
                             f"--json), each with {sorted(REPORT_KEYS)}")
        docs.extend(d)
    return docs


REPORT_KEYS = {"seed", "events", "objects", "attempts"}


def _band(x, edges) -> int:
    """The band of ``edges`` holding x (the first or last for values beyond them)."""
    for k in range(len(edges) - 1):
        if x < edges[k + 1]:
            return k
    return len(edges) - 2


def _held_label(doc, attempt: int) -> tuple[int, str]:
    """(object index, true label) the attempt held by the truth; (-1, "") if none."""
    for a in doc["attempts"]:
        if a["index"] == attempt and a["held_truth"] >= 0:
            return a["held_truth"], doc["objects"][a["held_truth"]]["true_label"]
    return -1, ""


def _by_attempt(doc, marker):
    """(attempt, event) for each of the report's events but the markers themselves: the
    attempt is the one the last event matching `marker` named (-1 before any)."""
    current = -1
    for e in doc["events"]:
        if (m := marker.search(e)):
            current = int(m.group(1))
        else:
            yield current, e


def answers(docs) -> dict:
    """{(seed, name, label, confidence): right} over objects with a label."""
    out = {}
    for d in docs:
        for o in d["objects"]:
            c = o.get("confidence")
            if not o.get("predicted") or c is None or c != c:
                continue
            out[(d["seed"], o["name"], o["predicted"], round(c, 4))] = \
                o["predicted"] == o["true_label"]
    return out


def regrasps(docs) -> dict:
    """{(seed, event): (first right or None when not used, second right)}: each scan judged
    against what its own attempt held (the first attempt's object, and the re-grasp's: the
    attempt of the last grasp event before the re-grasp's answer)."""
    out = {}
    for d in docs:
        for current, e in _by_attempt(d, _ATTEMPT):
            m = _REGRASP.search(e)
            if not m:
                continue
            _, before = _held_label(d, int(m.group(1)))
            _, now = _held_label(d, current)
            if not now:
                continue
            first = None if m.group(4) is None or not before else m.group(4) == before
            out[(d["seed"], e)] = (first, m.group(2) == now)
    return out


def placements(docs) -> dict:
    """{(seed, event): (new voxels, the object really in that bin at the end)}."""
    out = {}
    for d in docs:
        for held, e in _by_attempt(d, _LIFTED):
            if (m := _PLACED.search(e)) and held >= 0:
                i, _ = _held_label(d, held)
                if i >= 0:
                    out[(d["seed"], e)] = (int(m.group(1)), d["objects"][i]["final_location"]
                                           == f"bin:{m.group(2)}")
    return out


def _dropped_in_scan(doc) -> set:
    """The attempts whose object fell out during its scan (the event follows the attempt's
    own events)."""
    return {current for current, e in _by_attempt(doc, _ATTEMPT)
            if "dropped during the scan" in e and current >= 0}


def falls(docs) -> dict:
    """{(seed, event): (views integrated before the fall, where the object lay at the end:
    'floor', 'table', 'bin' or what the truth says)} over falls during a scan."""
    out = {}
    for d in docs:
        for current, e in _by_attempt(d, _ATTEMPT):
            if (m := _FELL.search(e)):
                i, _ = _held_label(d, current)
                where = d["objects"][i]["final_location"] if i >= 0 else "?"
                out[(d["seed"], e)] = (int(m.group(1)), where.split(":")[0])
    return out


def lifts(docs, regripped: bool = False) -> dict:
    """{(seed, grasp, close, lift): (closed further while lifting, rad; fell out during the
    scan)} over first lifts (not re-grips), or with ``regripped`` over the lifts after a
    re-grip (the attempt's hand angles are the re-grip's)."""
    out = {}
    for d in docs:
        dropped = _dropped_in_scan(d)
        for a in d["attempts"]:
            if not a["success"] or bool(a.get("regrip")) != regripped:
                continue
            c, lf = a["hand_after_close_rad"], a["hand_after_lift_rad"]
            out[(d["seed"], a["grasp"], round(c, 4), round(lf, 4))] = (c - lf,
                                                                       a["index"] in dropped)
    return out


def scan_creep(docs) -> dict:
    """{(seed, grasp, close): (largest closing while held, rad; fell; closing 1 s before the
    fall or None)} over attempts with hand samples."""
    out = {}
    for d in docs:
        dropped = _dropped_in_scan(d)
        for a in d["attempts"]:
            scans = a.get("scan_hand_rad") or []
            if scans and not isinstance(scans[0], list):
                scans = [scans]                  # one list for all scans (commit 5bc60c0)
            for k, h in enumerate(scans):
                h = _until_empty(h)
                if not h:
                    continue
                # A fall ends the attempt's last scan.
                fell = a["index"] in dropped and k == len(scans) - 1
                ahead = (h[0] - min(h[:-SAMPLES_PER_S])) if fell and len(h) > SAMPLES_PER_S \
                    else None
                out[(d["seed"], a["grasp"], round(a["hand_after_close_rad"], 4), k)] = (
                    h[0] - min(h), fell, ahead)
    return out


def _until_empty(h) -> list:
    """The hand samples up to the one where the fingers closed on nothing."""
    for k in range(1, len(h)):
        if h[k] < h[k - 1] - FALL_STEP_RAD:
            return list(h[:k])
    return list(h)


def _rows(values, edges, fmt) -> list[str]:
    """Per band: count, and how many are True."""
    n, t = [0] * (len(edges) - 1), [0] * (len(edges) - 1)
    for x, ok in values:
        k = _band(x, edges)
        n[k] += 1
        t[k] += bool(ok)
    return [f"  {fmt(edges[k], edges[k + 1]):<18}{n[k]:>6}{t[k]:>7}" for k in range(len(n))]


def _rad_band(digits: int):
    """A band's row label for angles in rad: "< hi" (open below), ">= lo" (open above) or
    "lo-hi", with ``digits`` decimals."""
    return lambda lo, hi: (f"< {hi:.{digits}f} rad" if lo < -0.5 else f">= {lo:.{digits}f} rad"
                           if hi > 5 else f"{lo:.{digits}f}-{hi:.{digits}f} rad")


def report(docs, sources) -> str:
    a, r, p, s = answers(docs), regrasps(docs), placements(docs), lifts(docs)
    lines = [f"benchmarks.evidence over {len(docs)} episode reports ({', '.join(sources)})", ""]
    lines += [f"answers (final, per object): {len(a)}", f"  {'confidence':<18}{'n':>6}"
              f"{'right':>7}"]
    lines += _rows([(c, ok) for (_, _, _, c), ok in a.items()], CONFIDENCE_BANDS,
                   lambda lo, hi: f"[{lo:.2f}, {min(hi, 1.0):.2f}{']' if hi > 1 else ')'}")
    first = [f for f, _ in r.values() if f is not None]
    lines += ["", f"re-grasps: {len(r)}; first scan right {sum(first)} of {len(first)} used, "
              f"second scan right {sum(x for _, x in r.values())} of {len(r)}"]
    lines += ["", f"placement checks: {len(p)}", f"  {'new voxels':<18}{'n':>6}{'in bin':>7}"]
    lines += _rows(p.values(), VOXEL_BANDS,
                   lambda lo, hi: f"{lo}-{hi - 1}" if hi < 10 ** 9 else f">= {lo}")
    lines += ["", f"first lifts: {len(s)}", f"  {'closed further':<18}{'n':>6}{'fell':>7}"]
    lines += _rows(s.values(), SLIP_BANDS,
                   _rad_band(2))
    s2 = lifts(docs, regripped=True)
    again = {(d["seed"], a["grasp"]) for d in docs for a in d["attempts"]
             if a.get("reason", "").startswith("slipped after the re-grip")}
    lines += ["", f"lifts after a re-grip, on to the scan: {len(s2)} (and {len(again)} that "
              "slipped again, set down for another grasp)",
              f"  {'closed further':<18}{'n':>6}{'fell':>7}"]
    lines += _rows(s2.values(), REGRIP_SLIP_BANDS,
                   _rad_band(2))
    c = scan_creep(docs)
    lines += ["", f"scans with hand samples: {len(c)}",
              f"  {'closed in scan':<18}{'n':>6}{'fell':>7}"]
    lines += _rows([(x, f) for x, f, _ in c.values()], CREEP_BANDS,
                   _rad_band(3))
    ahead = sorted(round(a, 4) for _, f, a in c.values() if f and a is not None)
    lines.append(f"  falls: closed by {ahead} rad 1 s before falling" if ahead else
                 "  no fall with 1 s of samples before it")
    f = falls(docs)
    places = ("floor", "table", "bin")      # where it lay at the end: a bin = picked again
    lines += ["", f"falls during the scan: {len(f)}, by where the object ended (on the floor: "
              "lost; in a bin: picked again from the table)",
              f"  {'views':<18}{'n':>6}" + "".join(f"{w:>7}" for w in places)]
    for lo, hi, name in FALL_VIEWS:
        ends = [w for v, w in f.values() if lo <= v <= hi]
        lines.append(f"  {name:<18}{len(ends):>6}" + "".join(f"{ends.count(w):>7}"
                                                            for w in places))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("reports", type=Path, nargs="+", help="benchmarks.pile --json files")
    p.add_argument("--out", type=Path, default=RESULTS, help="report file ('-': none)")
    args = p.parse_args(argv)
    try:
        docs = load_reports(args.reports)
    except (OSError, ValueError) as e:
        p.error(str(e))
    write_report(report(docs, [x.name for x in args.reports]), args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
