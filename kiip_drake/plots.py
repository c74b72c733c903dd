"""PNG figures of KIIP results (matplotlib, no pyplot state: safe in scripts, tests, threads).

Every function draws one figure, writes it to ``path`` (directories created; the format comes
from the suffix, PNG by default) and returns the ``Path``. Bad input raises ValueError naming
the argument.

* ``plot_grid(grid, path)``                    — slices and a 3D view of a scan's grid
* ``plot_confusion(matrix, class_names, path)`` — a confusion matrix (rows: true class)
* ``plot_accuracy_vs_grips(table, path)``      — accuracy against the number of grips per class
* ``plot_training_curve(losses, path)``        — loss (and optional accuracy) per epoch
* ``plot_episode(report, path)``               — a pile episode's outcome per object
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

DPI = 110


def _figure(width_in: float, height_in: float):
    from matplotlib.figure import Figure
    return Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path


def voxel_quads(filled: np.ndarray):
    """The faces of the filled voxels of a boolean (n, n, n) grid that are not shared with
    another filled voxel: returns (corners (M, 4, 3) in voxel units, counter-clockwise seen from
    outside; ijk (M, 3), the voxel of each face; direction (M,), 0..5 = -x, +x, -y, +y, -z,
    +z). Voxel (i, j, k) spans [i, i+1] x [j, j+1] x [k, k+1]."""
    occ = np.asarray(filled, bool)
    n = occ.shape
    padded = np.pad(occ, 1)
    corners, voxels, directions = [], [], []
    for axis in range(3):
        a1, a2 = [a for a in range(3) if a != axis]
        for side in (0, 1):
            lo = [1, 1, 1]
            lo[axis] += 1 if side else -1
            neighbour = padded[lo[0]:lo[0] + n[0], lo[1]:lo[1] + n[1], lo[2]:lo[2] + n[2]]
            ijk = np.argwhere(occ & ~neighbour)
            quad = np.zeros((4, 3))
            quad[:, axis] = side
            # Counter-clockwise about the outward normal.
            order = ([0, 0, 1, 1], [0, 1, 1, 0]) if side else ([0, 1, 1, 0], [0, 0, 1, 1])
            if axis == 1:
                order = order[::-1]
            quad[:, a1], quad[:, a2] = order
            corners.append(ijk[:, None, :] + quad[::-1][None])
            voxels.append(ijk)
            directions.append(np.full(len(ijk), 2 * axis + side))
    return (np.concatenate(corners), np.concatenate(voxels).astype(np.int64),
            np.concatenate(directions))


# Brightness of each face direction (-x, +x, -y, +y, -z, +z): unlit meshes still read as 3D.
FACE_SHADE = np.array([0.75, 0.85, 0.8, 0.9, 0.6, 1.0])


def _grid_array(grid) -> np.ndarray:
    g = np.asarray(grid)
    if g.ndim != 3 or len(set(g.shape)) != 1 or g.shape[0] < 1:
        raise ValueError(f"grid must be an (n, n, n) array, got shape {g.shape}")
    if not np.issubdtype(g.dtype, np.number) and g.dtype != np.bool_:
        raise ValueError(f"grid must be numeric, got dtype {g.dtype}")
    if not np.all(np.isfinite(g)) or np.any(g < 0):
        raise ValueError("grid must hold finite values >= 0 (occupancy or point counts)")
    return g.astype(np.float64)


def plot_grid(grid, path, *, title: str | None = None, voxel_size_m: float | None = None,
              grid_origin_G=None, min_points: int | None = None) -> Path:
    """Slices and a 3D view of a KIIP grid, indexed [i, j, k] along x_G, y_G, z_G.

    ``grid`` is an occupancy grid (0/1) or a count grid (points per voxel); counts are shown on a
    colour scale, occupancy in one colour. ``min_points`` (counts only) is the occupancy
    threshold: voxels below it are drawn in grey in the slices and left out of the 3D view
    (default: every voxel with a point is filled). Panels: the three orthogonal slices through
    the centroid of the filled voxels (x-y at k, x-z at j, y-z at i), the projection along z (the
    number of filled voxels in each column), and the filled voxels in 3D. With
    ``voxel_size_m`` (and ``grid_origin_G``, the corner of voxel (0, 0, 0) in G, m) the slice
    axes are in cm of the gripper frame; otherwise in voxel indices.
    """
    from matplotlib import colormaps
    from matplotlib.colors import Normalize

    g = _grid_array(grid)
    n = g.shape[0]
    is_counts = g.max() > 1
    threshold = float(min_points) if (is_counts and min_points) else 1.0
    filled = g >= threshold
    if filled.any():
        centroid = np.rint(np.argwhere(filled).mean(axis=0)).astype(int)
    else:
        centroid = np.array([n // 2] * 3)
    vmax = float(np.percentile(g[filled], 99)) if (is_counts and filled.any()) else 1.0
    norm = Normalize(threshold - 0.5 if is_counts else 0.0, max(vmax, threshold))
    cmap = colormaps["viridis"]
    if voxel_size_m:
        unit, size = "cm", 100.0 * float(voxel_size_m)
        origin = (100.0 * np.asarray(grid_origin_G, float) if grid_origin_G is not None
                  else np.zeros(3))
        if origin.shape != (3,):
            raise ValueError(f"grid_origin_G must be a 3-vector, got shape {origin.shape}")
    else:
        unit, size, origin = "voxel", 1.0, np.zeros(3)

    def extent(a, b):
        return [origin[a], origin[a] + n * size, origin[b], origin[b] + n * size]

    fig = _figure(12.0, 7.6)
    spec = fig.add_gridspec(2, 3)
    slices = [
        (f"x-y slice at k={centroid[2]}", g[:, :, centroid[2]].T, 0, 1),
        (f"x-z slice at j={centroid[1]}", g[:, centroid[1], :].T, 0, 2),
        (f"y-z slice at i={centroid[0]}", g[centroid[0], :, :].T, 1, 2),
    ]
    names = "xyz"
    axes, image = [], None
    for col, (label, data, a, b) in enumerate(slices):
        ax = fig.add_subplot(spec[0, col])
        axes.append(ax)
        ax.set_facecolor("white")
        below = np.ma.masked_where(~((data > 0) & (data < threshold)), data)
        ax.imshow(below, origin="lower", extent=extent(a, b), cmap="Greys", vmin=0,
                  vmax=1.6 * threshold, interpolation="nearest")
        image = ax.imshow(np.ma.masked_where(data < threshold, data), origin="lower",
                          extent=extent(a, b), cmap=cmap, norm=norm, interpolation="nearest")
        ax.set_title(label, fontsize=9)
        ax.set_xlabel(f"{names[a]}_G [{unit}]")
        ax.set_ylabel(f"{names[b]}_G [{unit}]")
    fig.colorbar(image, ax=axes, shrink=0.85,
                 label="points per voxel" if is_counts else "occupied")

    ax = fig.add_subplot(spec[1, 0])
    column = filled.sum(axis=2).T.astype(float)
    proj = ax.imshow(np.ma.masked_where(column == 0, column), origin="lower",
                     extent=extent(0, 1), cmap="magma_r", vmin=0,
                     vmax=max(1.0, column.max()), interpolation="nearest")
    fig.colorbar(proj, ax=ax, shrink=0.85, label="filled voxels in the column")
    ax.set_title("projection along z_G", fontsize=9)
    ax.set_xlabel(f"x_G [{unit}]")
    ax.set_ylabel(f"y_G [{unit}]")

    ax3 = fig.add_subplot(spec[1, 1:], projection="3d")
    if filled.any():
        # The exposed faces of the filled voxels, coloured by count and shaded by direction.
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection
        quads, ijk, direction = voxel_quads(filled)
        base = (cmap(norm(g[tuple(ijk.T)])) if is_counts
                else np.tile([0.2, 0.45, 0.75, 1.0], (len(ijk), 1)))
        colours = base.copy()
        colours[:, :3] *= FACE_SHADE[direction][:, None]
        ax3.add_collection3d(Poly3DCollection(quads, facecolors=colours,
                                              edgecolors=(0, 0, 0, 0.12), linewidths=0.2))
    for setter in (ax3.set_xlim, ax3.set_ylim, ax3.set_zlim):
        setter(0, n)
    ax3.set_box_aspect((1, 1, 1))
    ax3.set_xlabel("i (x_G)")
    ax3.set_ylabel("j (y_G)")
    ax3.set_zlabel("k (z_G)")
    ax3.view_init(elev=22, azim=-60)
    ax3.set_title(f"{int(filled.sum())} filled voxels"
                  + (f" (>= {threshold:g} points)" if is_counts else ""), fontsize=9)
    fig.suptitle(title or f"KIIP grid {n}x{n}x{n}")
    return _save(fig, path)


def plot_grid_projections(rows, path, *, title: str | None = None) -> Path:
    """Side views of KIIP grids in gripper-frame cm, to compare crops: ``rows`` is a list of
    (row title, [(panel title, grid (n, n, n), grid_origin_G (3,) m, voxel_size_m)]); each
    grid is drawn as its projections along x_G (the y-z plane) and along y_G (the x-z plane),
    z_G (the approach, away from the palm) to the right, with its crop's outline. Grids of
    different crops share the axes, so an object cut by one crop's end shows as such."""
    from matplotlib.patches import Rectangle

    rows = list(rows)
    if not rows or not all(panels for _, panels in rows):
        raise ValueError("plot_grid_projections needs rows with at least one grid each")
    cols = max(len(panels) for _, panels in rows)
    fig = _figure(3.1 * 2 * cols, 1.9 * len(rows) + 0.6)
    spec = fig.add_gridspec(len(rows), 2 * cols)
    boxes = [(100 * np.asarray(o, float), 100 * float(v) * _grid_array(g).shape[0])
             for _, panels in rows for _, g, o, v in panels]
    z_lo = min(o[2] for o, _ in boxes) - 0.5
    z_hi = max(o[2] + e for o, e in boxes) + 0.5
    for r, (row_title, panels) in enumerate(rows):
        for c, (panel_title, grid, origin, voxel) in enumerate(panels):
            g = _grid_array(grid) > 0
            n = g.shape[0]
            o, e = 100 * np.asarray(origin, float), 100 * float(voxel) * n
            for k, (axis, other, name) in enumerate(((0, 1, "y"), (1, 0, "x"))):
                ax = fig.add_subplot(spec[r, 2 * c + k])
                proj = g.any(axis=axis)        # (other, z)
                ax.imshow(np.ma.masked_where(~proj, proj.astype(float)), origin="lower",
                          extent=[o[2], o[2] + e, o[other], o[other] + e], cmap="Blues",
                          vmin=0, vmax=1.2, interpolation="nearest", aspect="equal")
                ax.add_patch(Rectangle(
                    (o[2], o[other]), e, e, fill=False, lw=1.0, ec="0.3", ls="--"))
                ax.set_xlim(z_lo, z_hi)
                ax.set_ylim(o[other] - 0.5, o[other] + e + 0.5)
                ax.set_xlabel("z_G [cm]", fontsize=7)
                ax.set_ylabel(f"{name}_G [cm]", fontsize=7)
                ax.tick_params(labelsize=6)
                if k == 0:
                    ax.set_title(f"{row_title}: {panel_title} ({int(g.sum())} voxels)"
                                 if c == 0 and row_title else f"{panel_title} "
                                 f"({int(g.sum())} voxels)", fontsize=7, loc="left")
    if title:
        fig.suptitle(title, fontsize=9)
    return _save(fig, path)


def plot_confusion(matrix, class_names, path, *, normalize: bool = True,
                   title: str | None = None) -> Path:
    """A confusion matrix: ``matrix[t, p]`` = number of scans of true class t predicted as p
    (K x K; or K x (K+1) whose last column counts "unknown" answers). With ``normalize`` each
    row is shown as a fraction of its scans (the counts are printed in every cell); the title
    gives the overall accuracy."""
    m = np.asarray(matrix, dtype=float)
    names = [str(c) for c in class_names]
    k = len(names)
    if m.ndim != 2 or m.shape[0] != k or m.shape[1] not in (k, k + 1):
        raise ValueError(f"matrix has shape {m.shape}; expected ({k}, {k}) or ({k}, {k + 1}) "
                         f"for {k} class names")
    if not np.all(np.isfinite(m)) or np.any(m < 0):
        raise ValueError("matrix must hold finite counts >= 0")
    rows = m.sum(axis=1, keepdims=True)
    shown = np.divide(m, rows, out=np.zeros_like(m), where=rows > 0) if normalize else m
    columns = names + (["unknown"] if m.shape[1] == k + 1 else [])
    size = 2.4 + 0.55 * max(k, 2)
    fig = _figure(size + 1.2, size)
    ax = fig.add_subplot()
    image = ax.imshow(shown, cmap="Blues", vmin=0, vmax=1.0 if normalize else max(m.max(), 1))
    fig.colorbar(image, ax=ax, shrink=0.8, label="fraction of true class" if normalize
                 else "scans")
    ax.set_xticks(range(len(columns)), columns, rotation=45, ha="right")
    ax.set_yticks(range(k), names)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    top = shown.max() if shown.size else 1.0
    for (t, p), value in np.ndenumerate(m):
        frac = shown[t, p]
        text = f"{int(value)}" if not normalize else f"{frac:.2f}\n({int(value)})"
        ax.text(p, t, text, ha="center", va="center", fontsize=8,
                color="white" if frac > 0.6 * top else "black")
    total = m.sum()
    accuracy = np.trace(m[:, :k]) / total if total else float("nan")
    ax.set_title(title or f"confusion matrix — accuracy {accuracy:.3f} ({int(total)} scans)")
    return _save(fig, path)


def _accuracy_rows(table) -> dict[str, dict[float, np.ndarray]]:
    """Normalizes ``plot_accuracy_vs_grips``' table to {method: {grips: accuracies}}."""
    out: dict[str, dict[float, list[float]]] = {}

    def add(method, grips, acc):
        values = np.atleast_1d(np.asarray(acc, dtype=float)).ravel()
        if not np.isfinite(float(grips)) or float(grips) < 0:
            raise ValueError(f"table: grips {grips!r} of {method!r} must be a number >= 0")
        if values.size == 0 or not np.all((values >= 0) & (values <= 1)):
            raise ValueError(f"table: accuracy {acc!r} of {method!r} at {grips} grips must be "
                             "in [0, 1]")
        out.setdefault(str(method), {}).setdefault(float(grips), []).extend(values.tolist())

    if isinstance(table, Mapping):
        for method, series in table.items():
            if isinstance(series, Mapping):
                for grips, acc in series.items():
                    add(method, grips, acc)
            else:
                for row in series:
                    add(method, row[0], row[1])
    elif isinstance(table, Sequence) and not isinstance(table, (str, bytes)):
        for row in table:
            if isinstance(row, Mapping):
                add(row["method"], row["grips"], row["accuracy"])
            else:
                add(row[0], row[1], row[2])
    else:
        raise ValueError("table must be a mapping {method: {grips: accuracy}} or a sequence of "
                         "(method, grips, accuracy) rows")
    if not out:
        raise ValueError("table is empty")
    return {m: {g: np.asarray(v) for g, v in sorted(s.items())} for m, s in out.items()}


def plot_accuracy_vs_grips(table, path, *, title: str | None = None,
                           chance: float | None = None) -> Path:
    """Accuracy against the number of grips (training scans) per class, one line per method,
    as in the paper's figure.

    ``table`` is either ``{method: {grips: accuracy}}`` (an accuracy may be a list, one per
    trial: the mean is drawn with a band of +- one standard deviation), ``{method: [(grips,
    accuracy), ...]}``, or rows ``[(method, grips, accuracy), ...]`` / ``[{"method": ...,
    "grips": ..., "accuracy": ...}, ...]``. Accuracies are fractions in [0, 1]. ``chance``
    draws a dashed line (e.g. 1/K)."""
    rows = _accuracy_rows(table)
    fig = _figure(6.4, 4.2)
    ax = fig.add_subplot()
    for method, series in rows.items():
        grips = np.array(list(series))
        mean = np.array([v.mean() for v in series.values()])
        std = np.array([v.std() for v in series.values()])
        (line,) = ax.plot(grips, mean, marker="o", label=method)
        if np.any(std > 0):
            ax.fill_between(grips, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    if chance is not None:
        ax.axhline(chance, color="grey", linestyle="--", linewidth=1, label="chance")
    from matplotlib.ticker import MaxNLocator
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("grips per class (training scans)")
    ax.set_ylabel("accuracy")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title or "accuracy vs. grips")
    return _save(fig, path)


def plot_training_curve(losses, path, *, val_losses=None, accuracy=None, val_accuracy=None,
                        title: str | None = None, xlabel: str = "epoch") -> Path:
    """Training loss per epoch (or step), with optional validation loss and (on a second axis)
    training/validation accuracy in [0, 1]. ``losses`` may also be a mapping {name: sequence}
    of several loss curves. The loss axis is logarithmic when every loss is > 0 and they span
    more than a factor of 20."""
    curves = dict(losses) if isinstance(losses, Mapping) else {"train loss": losses}
    if val_losses is not None:
        curves["validation loss"] = val_losses
    arrays = {}
    for name, values in curves.items():
        a = np.asarray(values, dtype=float).ravel()
        if a.size == 0 or not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: losses must be a non-empty sequence of finite numbers")
        arrays[name] = a
    fig = _figure(6.4, 4.0)
    ax = fig.add_subplot()
    for name, a in arrays.items():
        ax.plot(np.arange(1, a.size + 1), a, label=name)
    every = np.concatenate(list(arrays.values()))
    if np.all(every > 0) and every.max() / every.min() > 20:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("loss")
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    accs = {k: v for k, v in (("train accuracy", accuracy),
                              ("validation accuracy", val_accuracy)) if v is not None}
    if accs:
        ax2 = ax.twinx()
        for (name, values), style in zip(accs.items(), ("-.", ":")):
            a = np.asarray(values, dtype=float).ravel()
            if a.size == 0 or not np.all((a >= 0) & (a <= 1)):
                raise ValueError(f"{name} must be a non-empty sequence in [0, 1]")
            ax2.plot(np.arange(1, a.size + 1), a, style, color="black", label=name)
        ax2.set_ylim(0, 1.02)
        ax2.set_ylabel("accuracy")
        h2, l2 = ax2.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    ax.legend(handles, labels, loc="center right")
    ax.set_title(title or "training curve")
    return _save(fig, path)


OUTCOME_COLOURS = {"placed": "tab:green", "unscanned": "tab:olive", "unconfirmed": "tab:cyan",
                   "dropped": "tab:orange", "knocked_off": "tab:red", "given_up": "tab:purple",
                   "left": "tab:grey", "carried": "tab:brown", "fell_into_bin": "tab:pink"}


def plot_episode(report, path, *, title: str | None = None) -> Path:
    """A pile episode's outcome per object (``report``: ``EpisodeResult.to_json()``, the JSON of
    ``kiip run --json``): grasp attempts and scan robot time per object as bars coloured by the
    outcome, each row labelled with the true and the predicted label (a ``?`` marks an
    "unknown" answer) and where the object ended up; the title gives the totals."""
    objects = report.get("objects") if isinstance(report, Mapping) else None
    if not objects:
        raise ValueError("report must be an episode report (EpisodeResult.to_json()) with "
                         "'objects'")
    names = [f"{o['name']}: {o['true_label']}" for o in objects]
    colours = [OUTCOME_COLOURS.get(o["outcome"], "tab:grey") for o in objects]
    y = np.arange(len(objects))[::-1]
    fig = _figure(8.0, 1.4 + 0.55 * len(objects))
    ax_att, ax_scan = fig.subplots(1, 2, sharey=True, width_ratios=[1, 2])
    ax_att.barh(y, [o["attempts"] for o in objects], color=colours)
    ax_att.set_yticks(y, names)
    ax_att.set_xlabel("grasp attempts")
    from matplotlib.ticker import MaxNLocator
    ax_att.xaxis.set_major_locator(MaxNLocator(integer=True))
    scan_s = [o["scan_sim_s"] for o in objects]
    ax_scan.barh(y, scan_s, color=colours)
    top = max(scan_s + [1.0])
    for yi, o, s in zip(y, objects, scan_s):
        answer = (o["predicted"] or "-") + ("?" if o["unknown"] else "")
        ax_scan.text(s + 0.02 * top, yi, f"-> {answer}; {o['outcome']} ({o['final_location']})",
                     va="center", fontsize=8)
    ax_scan.set_xlim(0, top * 2.2)
    ax_scan.set_xlabel("scan robot time (s)")
    for ax in (ax_att, ax_scan):
        ax.grid(axis="x", alpha=0.3)
    t = report.get("totals", {})
    from matplotlib.patches import Patch
    used = dict.fromkeys(o["outcome"] for o in objects)
    ax_scan.legend(handles=[Patch(color=OUTCOME_COLOURS.get(k, "tab:grey"), label=k)
                            for k in used], loc="lower right", fontsize=8)
    fig.suptitle(title or (f"{t.get('cleared', '?')}/{t.get('objects', '?')} objects in bins, "
                           f"{t.get('correct', '?')}/{t.get('placed', '?')} classified correctly, "
                           f"{t.get('successful_attempts', '?')}/{t.get('attempts', '?')} "
                           "grasps lifted an object"))
    return _save(fig, path)
