"""preview.png: the floor plan (rooms, walls, doors, instances coloured by class, trajectories)
beside a strip of sample colour / depth / instance frames. Every class has its own colour
(class_colours), and the mapping run is drawn over the runs that retrace it (path_style)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simgen.pipeline.rooms import find_room_type

FALLBACK_FILL = "#eee"  # a room type no longer registered (a scene read from a file)
TRAJ_COLOURS = ("#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")
# matplotlib's qualitative maps, one after the other: 60 distinct colours for the classes.
CLASS_COLOURMAPS = ("tab20", "tab20b", "tab20c")
GOLDEN_RATIO = 0.618033988749895


def mask_colours(ids: np.ndarray) -> np.ndarray:
    """A stable random colour per instance id, black for background."""
    palette = np.random.default_rng(7).uniform(0.15, 1.0, (int(ids.max()) + 1, 3))
    palette[0] = 0
    return palette[ids]


def palette_colour(position: int) -> tuple[float, float, float]:
    """The colour of a class at `position`: CLASS_COLOURMAPS' colours in order, then hues a
    golden-ratio step apart."""
    import colorsys

    from matplotlib import colormaps

    for name in CLASS_COLOURMAPS:
        colours = colormaps[name].colors
        if position < len(colours):
            return tuple(float(c) for c in colours[position])
        position -= len(colours)
    return colorsys.hsv_to_rgb((position * GOLDEN_RATIO) % 1.0, 0.65, 0.85)


def class_colours(classes) -> dict[str, tuple[float, float, float]]:
    """A colour per class name, distinct and the same in every scene: a catalog class's is its
    position among the catalog's built-in classes (simgen.catalog.CLASSES, fixed at import, so
    user assets registered in one process and not another change nothing); other classes (user
    assets) follow in name order."""
    from simgen.catalog import CLASSES

    names = set(classes)
    order = {c: k for k, c in enumerate(CLASSES)}
    others = sorted(names - set(order))
    order.update({c: len(CLASSES) + k for k, c in enumerate(others)})
    return {c: palette_colour(order[c]) for c in names}


def path_style(mapping_run: bool) -> dict:
    """Line options of a trajectory: the mapping run thin and solid on top, the others wider,
    dashed and translucent below it, so that a run retracing it stays visible."""
    if mapping_run:
        return {"lw": 1.4, "zorder": 8}
    return {"lw": 3.2, "alpha": 0.55, "ls": (0, (4, 2)), "zorder": 6}


def _is_mapping_run(scene: dict, k: int) -> bool:
    """scene.json's mapping_run of sequence k (a scene without the record: seq_00)."""
    sequences = scene.get("sequences") or []
    return bool(sequences[k].get("mapping_run")) if k < len(sequences) else k == 0


def room_fill(room_type: str) -> str:
    """The floor-plan colour of a room of `room_type` (simgen.pipeline.rooms)."""
    registered = find_room_type(room_type)
    return registered.preview_fill if registered is not None else FALLBACK_FILL


def _draw_plan(ax, scene: dict, paths: list[np.ndarray]) -> None:
    from matplotlib.patches import Polygon, Rectangle

    for room in scene["rooms"]:
        poly = np.array(room["polygon"])
        ax.add_patch(Polygon(poly, closed=True, fc=room_fill(room["type"]),
                             ec="none", zorder=0))
        cx, cy = poly.mean(axis=0)
        ax.text(cx, cy, f"{room['id']}: {room['type'].replace('_', ' ')}", ha="center",
                va="center", fontsize=7, color="#555", zorder=5,
                bbox={"fc": "white", "ec": "none", "alpha": 0.6, "pad": 1})
    for w in scene["walls"]:
        if w["min"][2] > 0.01:
            continue  # lintels above doors
        (x0, y0, _), (x1, y1, _) = w["min"], w["max"]
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fc="#333", ec="none", zorder=2))
    for d in scene["doors"]:
        (ax_, ay), (bx, by) = _door_segment(d)
        ax.plot([ax_, bx], [ay, by], color="#f0a020", lw=3, solid_capstyle="butt", zorder=3)
    seen_classes = {}
    fills = class_colours(i["class"] for i in scene["instances"])
    for inst in sorted(scene["instances"], key=lambda i: i["support"] is not None):
        (x0, y0, _), (x1, y1, _) = inst["aabb"]
        on_top = inst["support"] is not None
        patch = Rectangle((x0, y0), x1 - x0, y1 - y0, fc=fills[inst["class"]], ec="black",
                          lw=0.6 if on_top else 0.3, alpha=0.95 if on_top else 0.8,
                          zorder=4 if on_top else 3)
        ax.add_patch(patch)
        seen_classes.setdefault(inst["class"], patch)
    for k, path in enumerate(paths):
        c = TRAJ_COLOURS[k % len(TRAJ_COLOURS)]
        style = path_style(_is_mapping_run(scene, k))
        ax.plot(path[:, 0], path[:, 1], color=c, label=f"seq_{k:02d}", **style)
        ax.plot(*path[0], marker="o", color=c, ms=5, zorder=style["zorder"] + 1)
        ax.plot(*path[-1], marker="s", color=c, ms=5, zorder=style["zorder"] + 1)
    counts = {}
    for inst in scene["instances"]:
        counts[inst["class"]] = counts.get(inst["class"], 0) + 1
    handles = [h for h in ax.get_lines() if h.get_label().startswith("seq_")]
    handles += [seen_classes[c] for c in sorted(seen_classes)]
    labels = [h.get_label() for h in handles if h.get_label().startswith("seq_")]
    labels += [f"{c} ({counts[c]})" for c in sorted(seen_classes)]
    ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7,
              frameon=False)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"floor plan: {_count(len(scene['rooms']), 'room')}, "
                 f"{_count(len(scene['instances']), 'instance')}", fontsize=9)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _door_segment(d: dict):
    x, y = d["centre"]
    h = d["width"] / 2
    return ((x, y - h), (x, y + h)) if d["axis"] == "x" else ((x - h, y), (x + h, y))


def make_preview(folder: Path, scene: dict, paths: list[np.ndarray], out_path: Path,
                 n_samples: int = 3, before_frames=lambda: True) -> None:
    """preview.png of the built `folder` (its frames from seq_00), drawn in two passes: the floor
    plan and the figure's frame first, then, once `before_frames()` has returned true, the
    sample frames' panels over it (nothing is written if it returns false). The pixels are those
    of one pass. simgen.io.scene_files runs the first pass while the renderer is set up and the
    second after the last frame."""
    # matplotlib's Figure and Agg canvas without pyplot (its import is a third of the preview's
    # time), fixed margins rather than bbox_inches="tight" (which draws the figure twice), and
    # the frames' own PNG writer rather than Pillow's: together half the time of the former
    # pyplot preview, with the same panels.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from simgen.io.dataset import encode_png, open_sequence

    fig = Figure(figsize=(16, 7.5), dpi=110)
    canvas = FigureCanvasAgg(fig)
    grid = fig.add_gridspec(n_samples, 5, width_ratios=[2.2, 0.6, 1, 1.12, 1], wspace=0.12,
                            hspace=0.12, left=0.045, right=0.985, bottom=0.07, top=0.95)
    _draw_plan(fig.add_subplot(grid[:, 0]), scene, paths)
    axes = [[fig.add_subplot(grid[row, 2 + col], xticks=[], yticks=[], visible=False)
             for col in range(3)] for row in range(n_samples)]
    canvas.draw()  # the first pass: the sample panels are hidden, their places left blank
    if not before_frames():
        return
    seq = open_sequence(Path(folder) / "seq_00")
    picks = np.linspace(0, len(seq) - 1, n_samples + 2)[1:-1].round().astype(int)
    second_pass = []
    for row, i in enumerate(picks):
        depth = seq.depth(i)
        ids = seq.instance(i)
        panels = [(seq.rgb(i), "colour"), (depth, "depth (m)"), (mask_colours(ids), "instances")]
        for col, (img, title) in enumerate(panels):
            ax = axes[row][col]
            ax.set_visible(True)
            second_pass.append(ax)
            if title.startswith("depth"):
                im = ax.imshow(np.where(depth > 0, depth, np.nan), cmap="turbo", vmin=0,
                               vmax=max(float(np.percentile(depth[depth > 0], 99)), 1.0)
                               if (depth > 0).any() else 1.0)
                bar = fig.colorbar(im, ax=ax, fraction=0.035, pad=0.01)
                bar.ax.tick_params(labelsize=6)
                second_pass.append(bar.ax)
            else:
                ax.imshow(img)
            n_vis = len(np.unique(ids)) - (1 if (ids == 0).any() else 0)
            label = f"{title}" + (f"  seq_00 frame {i}" if col == 0 else "")
            label += f"  ({n_vis} objects)" if col == 2 else ""
            ax.set_title(label, fontsize=8)
    for ax in second_pass:  # onto the first pass's pixels (matplotlib's blitting)
        fig.draw_artist(ax)
    image = np.asarray(canvas.buffer_rgba())[..., :3]
    Path(out_path).write_bytes(encode_png(image, deflate=deflate_preview))


def deflate_preview(raw: np.ndarray) -> bytes:
    """libdeflate at level 6: written once per build, so smaller rather than faster than the
    frames' level 1 (30 ms, and 2% smaller than zlib's level 6 in 40% of its time)."""
    import deflate

    return deflate.zlib_compress(raw, 6)
