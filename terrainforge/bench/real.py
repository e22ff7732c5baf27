"""The real-data suite: real retargeted clips with known support geometry (`supports.json`).

A folder in the layout of `../shared/data/terrain_real/<set>/`: motion files `<clip>.npz|.csv|.pkl`,
`supports.json` (per clip: `floor_z` and `supports`, gravity-aligned boxes with `top`, `center`,
`half_size`, `quat` w x y z), optionally the scene as `<clip>.scene.obj` or `<clip>.scene/` (a URDF
of meshes). Every clip is annotated by the pipeline and scored against the file:

- a support is *found* within a tolerance when one of our raised primitives has its top within
  the tolerance of the support's and most (`FOOTPRINT_SHARE`) of that primitive's footprint lies on
  the support's footprint, or when our floor is within the tolerance of it (a clip that never
  touches the ground has its lowest tread as its floor);
- precision: the share of our primitives that match a support within 5 cm;
- floor correctness: our floor is never above a level the feet stood on (every support in the
  file, and the true floor where a sole stayed on it for `GROUND_STANCE` s);
- height error: per support, |top - the nearest top among our primitives over it and the floor|;
- against the scene mesh: the height of our top faces above the mesh's upper surface under them,
  and the share of our box volume above that surface (free space the robot could move through).

Clips the loader cannot read are listed with the loader's reason, not scored.
"""

from __future__ import annotations

import json
import math
import time
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terrainforge.geometry import quat_to_matrix

REAL_TERRAIN_DIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "terrain_real"
MOTION_SUFFIXES = (".npz", ".csv", ".pkl")
TOLERANCES = (0.02, 0.05)        # "good" and the outer limit given 1-5 cm retargeting residuals
FOOTPRINT_SHARE = 0.5            # most of a primitive's footprint on the support's
FLOOR_SLACK = 0.02               # a floor this far above a stood-on level is still within residuals
GROUND_STANCE = 0.1              # s: the true floor counts as stood on after this long on it
MESH_STEP = 0.02                 # m: sampling of our boxes' top faces against the mesh


# ----------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class RealClip:
    set_name: str
    name: str
    motion: Path | None          # None: no motion file for this entry of supports.json
    truth: dict
    scene: Path | None


def real_sets(folders) -> list[Path]:
    """Folders holding a `supports.json`: each given folder itself, or its sub-folders; each set once
    however it was reached (a `--real` folder inside the shared one, a symlink to it)."""
    out, seen = [], set()
    for folder in folders:
        folder = Path(folder)
        if (folder / "supports.json").is_file():
            found = [folder]
        else:
            found = sorted(p.parent for p in folder.glob("*/supports.json")) if folder.is_dir() else []
        for f in found:
            if f.resolve() not in seen:
                seen.add(f.resolve())
                out.append(f)
    return out


def real_clips(folders) -> list[RealClip]:
    clips = []
    for folder in real_sets(folders):
        truth = json.loads((folder / "supports.json").read_text())
        for name in sorted(truth):
            motion = next((folder / f"{name}{s}" for s in MOTION_SUFFIXES if (folder / f"{name}{s}").is_file()), None)
            scene = next((p for p in (folder / f"{name}.scene.obj", folder / f"{name}.scene") if p.exists()), None)
            clips.append(RealClip(folder.name, name, motion, truth[name], scene))
    return clips


def load_scene(path: Path):
    """The scene as one trimesh.Trimesh: an OBJ, or a URDF folder's collision meshes (origin xyz
    and scale applied; rotations are not used by the data sets in this layout)."""
    import trimesh
    if path.is_file():
        return trimesh.util.concatenate(list(_meshes(trimesh.load(path, force="scene"))))
    urdf = next(path.glob("*.urdf"))
    parts = []
    for collision in ElementTree.parse(urdf).getroot().iter("collision"):
        mesh = collision.find("geometry/mesh")
        if mesh is None:
            continue
        m = trimesh.util.concatenate(list(_meshes(trimesh.load(path / mesh.get("filename"), force="scene"))))
        m.apply_scale(np.array([float(v) for v in (mesh.get("scale") or "1 1 1").split()]))
        origin = collision.find("origin")
        if origin is not None:
            m.apply_translation([float(v) for v in (origin.get("xyz") or "0 0 0").split()])
        parts.append(m)
    return trimesh.util.concatenate(parts)


def _meshes(scene):
    return scene.dump() if hasattr(scene, "dump") else [scene]


def upper_surface(triangles: np.ndarray, xy: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """(Q,) height of the highest triangle over each plan point; -inf where none.
    triangles (F, 3, 3), xy (Q, 2)."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    v0, v1 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
    det = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    ok = np.abs(det) > 1e-12                       # vertical faces hold no surface
    a, b, c, v0, v1, det = a[ok], b[ok], c[ok], v0[ok], v1[ok], det[ok]
    out = np.full(len(xy), -np.inf)
    for s in range(0, len(xy), chunk):
        p = xy[s:s + chunk, None, :] - a[None, :, :2]                  # (q, F, 2)
        u = (p[..., 0] * v1[:, 1] - p[..., 1] * v1[:, 0]) / det
        v = (v0[:, 0] * p[..., 1] - v0[:, 1] * p[..., 0]) / det
        inside = (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)
        z = a[:, 2] + u * (b[:, 2] - a[:, 2]) + v * (c[:, 2] - a[:, 2])
        out[s:s + chunk] = np.where(inside, z, -np.inf).max(axis=1)
    return out


# ----------------------------------------------------------------------------- scoring
def _footprint(center, half_size, quat):
    from shapely.geometry import Polygon
    rot = quat_to_matrix(np.asarray(quat, float))
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * np.asarray(half_size)[:2]
    return Polygon(np.asarray(center)[:2] + corners @ rot[:2, :2].T)


def _gravity_aligned(quat) -> bool:
    return bool(quat_to_matrix(np.asarray(quat, float))[2, 2] > 0.999)


def our_boxes(primitives) -> list[dict]:
    """Our primitives as plain dicts: top, footprint polygon, and whether they are horizontal tops."""
    out = []
    for p in primitives:
        level = _gravity_aligned(p.quat)
        out.append({"top": float(p.center[2] + p.half_size[2]) if level else float("nan"),
                    "bottom": float(p.center[2] - p.half_size[2]), "level": level,
                    "footprint": _footprint(p.center, p.half_size, p.quat), "category": p.category})
    return out


def _on(box: dict, support_fp) -> float:
    area = box["footprint"].area
    return box["footprint"].intersection(support_fp).area / area if area > 0 else 0.0


def score_clip(primitives, floor_z: float, truth: dict, ground_stood: bool) -> dict:
    """Figures of one clip (see the module docstring)."""
    supports = truth.get("supports", [])
    boxes = our_boxes(primitives)
    fps = [_footprint(s["center"], s["half_size"], s["quat"]) for s in supports]
    found = {tol: [] for tol in TOLERANCES}
    by_floor = 0
    errors = []
    matched = np.zeros(len(boxes), bool)
    for s, fp in zip(supports, fps):
        over = [b["top"] for b in boxes if b["level"] and _on(b, fp) >= FOOTPRINT_SHARE]
        gaps = np.abs(np.array(over + [floor_z]) - s["top"])      # the floor is the last candidate
        err = float(gaps.min())
        errors.append(err)
        for tol in TOLERANCES:
            found[tol].append(err <= tol)
        by_floor += int(err <= TOLERANCES[-1] and int(np.argmin(gaps)) == len(over))
        for i, b in enumerate(boxes):
            if b["level"] and abs(b["top"] - s["top"]) <= TOLERANCES[-1] and _on(b, fp) >= FOOTPRINT_SHARE:
                matched[i] = True
    stood = [s["top"] for s in supports] + ([truth.get("floor_z", 0.0)] if ground_stood else [])
    lowest = min(stood) if stood else truth.get("floor_z", 0.0)
    n = len(supports)
    return {
        "supports": n,
        "found2": int(sum(found[0.02])), "found5": int(sum(found[0.05])), "found_by_floor": by_floor,
        "recall2": sum(found[0.02]) / n if n else float("nan"),
        "recall5": sum(found[0.05]) / n if n else float("nan"),
        "primitives": len(boxes), "matching": int(matched.sum()), "spurious": int((~matched).sum()),
        "precision": float(matched.mean()) if len(boxes) else float("nan"),
        "floor_z": float(floor_z), "truth_floor_z": float(truth.get("floor_z", 0.0)),
        "floor_ok": bool(floor_z <= lowest + FLOOR_SLACK), "lowest_stood": float(lowest),
        "h_err_mean": float(np.mean(errors)) if errors else float("nan"),
        "h_err_max": float(np.max(errors)) if errors else float("nan"),
        "errors": errors,
        "missed": [s.get("name", str(i)) for i, (s, ok) in enumerate(zip(supports, found[0.05])) if not ok],
    }


def mesh_scores(primitives, scene, truth_floor: float) -> dict:
    """Our level boxes against the scene's upper surface (the true floor where the mesh has none):
    signed height of our top faces above it (sampled every MESH_STEP), and the share of our box
    volume lying above it."""
    tri = np.asarray(scene.triangles, float)
    heights, free, total = [], 0.0, 0.0
    for b in our_boxes(primitives):
        if not b["level"]:
            continue
        x0, y0, x1, y1 = b["footprint"].bounds
        xs, ys = np.meshgrid(np.arange(x0, x1, MESH_STEP) + MESH_STEP / 2, np.arange(y0, y1, MESH_STEP) + MESH_STEP / 2)
        xy = np.stack([xs.ravel(), ys.ravel()], axis=1)
        from shapely import contains_xy
        xy = xy[contains_xy(b["footprint"], xy[:, 0], xy[:, 1])]
        if not len(xy):
            continue
        surface = np.maximum(upper_surface(tri, xy), truth_floor)
        heights.append(b["top"] - surface)
        depth = max(b["top"] - b["bottom"], 1e-9)
        free += float(np.clip(b["top"] - np.maximum(surface, b["bottom"]), 0.0, depth).sum())
        total += depth * len(xy)
    h = np.concatenate(heights) if heights else np.zeros(0)
    return {"top_over_mesh_mean": float(h.mean()) if len(h) else float("nan"),
            "top_over_mesh_abs": float(np.abs(h).mean()) if len(h) else float("nan"),
            "top_over_mesh_p95": float(np.percentile(np.abs(h), 95)) if len(h) else float("nan"),
            "free_space_share": free / total if total > 0 else float("nan")}


def ground_was_stood_on(rep, floor_z: float) -> bool:
    """Whether a sole stayed within 2 cm of the true floor for GROUND_STANCE seconds in all."""
    from terrainforge.stages.evidence import foot_geoms, sole_height
    from terrainforge.links import FEET, in_group
    feet = [n for n in rep.link_names if in_group(n, FEET)]
    low = np.min([sole_height(rep, foot_geoms(rep, f)) for f in feet], axis=0)
    return bool((low <= floor_z + TOLERANCES[0]).sum() >= GROUND_STANCE * rep.fps)


def evaluate_real(clip: RealClip, model, params, picture: Path | None = None) -> dict:
    """Annotate one real clip and score it; {"unreadable": reason} when the loader refuses it."""
    from terrainforge.loaders import load_motion
    from terrainforge.pipeline import annotate_replay
    from terrainforge.stages.replay import replay
    row = {"set": clip.set_name, "clip": clip.name, "what": clip.truth.get("what", "")}
    if clip.motion is None:
        return {**row, "unreadable": "no motion file"}
    try:
        motion = load_motion(clip.motion)
    except Exception as error:         # the loader's one-line reason, whatever its kind
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        reason = reason.split(": ", 1)[1] if reason.startswith(str(clip.motion)) else reason
        return {**row, "unreadable": f"unreadable by loader ({reason})"}
    start = time.perf_counter()
    rep = replay(motion, model, params.replay)
    annotation = annotate_replay(rep, params)
    truth_floor = float(clip.truth.get("floor_z", 0.0))
    row.update(score_clip(annotation.primitives, annotation.floor_z, clip.truth,
                          ground_was_stood_on(rep, truth_floor)))
    row["seconds"] = round(motion.duration, 2)
    if clip.scene is not None:
        try:
            row.update(mesh_scores(annotation.primitives, load_scene(clip.scene), truth_floor))
        except Exception as error:
            row["mesh_error"] = f"{clip.scene.name}: {str(error).splitlines()[0]}"
    if picture is not None:
        from terrainforge.bench.plots import plot_real_clip
        plot_real_clip(clip, annotation, rep, picture)
        row["picture"] = picture.name
    row["annotate_seconds"] = round(time.perf_counter() - start, 2)
    return row


# ----------------------------------------------------------------------------- report
SUMMED = ("supports", "found2", "found5", "found_by_floor", "primitives", "matching", "spurious")


def summarize(rows: list[dict]) -> dict:
    """Overall figures: recalls and precision pooled over supports and primitives, floors counted,
    height errors pooled."""
    scored = [r for r in rows if "unreadable" not in r]
    out = {k: int(sum(r[k] for r in scored)) for k in SUMMED}
    out["clips"], out["unreadable"] = len(scored), len(rows) - len(scored)
    n, p = out["supports"], out["primitives"]
    out["recall2"] = out["found2"] / n if n else float("nan")
    out["recall5"] = out["found5"] / n if n else float("nan")
    out["precision"] = out["matching"] / p if p else float("nan")
    out["floor_ok"] = int(sum(r["floor_ok"] for r in scored))
    errors = np.concatenate([np.asarray(r["errors"], float) for r in scored] or [np.zeros(0)])
    out["h_err_mean"] = float(errors.mean()) if len(errors) else float("nan")
    out["h_err_p95"] = float(np.percentile(errors, 95)) if len(errors) else float("nan")
    meshed = [r for r in scored if "free_space_share" in r]
    for key in ("top_over_mesh_abs", "free_space_share"):
        values = [r[key] for r in meshed if math.isfinite(r[key])]
        out[key] = float(np.mean(values)) if values else float("nan")
    return out


HEADER = ("clip", "supports", "R@2cm", "R@5cm", "by floor", "primitives", "precision", "spurious",
          "floor", "floor ok", "h err cm", "top-mesh cm", "free vol")


def _cell(value, fmt="{:.2f}") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return fmt.format(value)


def rows_of(report: dict) -> list[list[str]]:
    lines = []
    for r in report["clips"]:
        name = f"{r['set']}/{r['clip']}"
        if "unreadable" in r:
            continue
        lines.append([name, str(r["supports"]), _cell(r["recall2"]), _cell(r["recall5"]), str(r["found_by_floor"]),
                      str(r["primitives"]), _cell(r["precision"]), str(r["spurious"]),
                      f"{r['floor_z']:.3f} ({r['lowest_stood']:.3f})", "yes" if r["floor_ok"] else "NO",
                      _cell(r["h_err_mean"] * 100, "{:.1f}"), _cell(r.get("top_over_mesh_abs", float("nan")) * 100, "{:.1f}"),
                      _cell(r.get("free_space_share"))])
    s = report["summary"]
    lines.append(["overall", str(s["supports"]), _cell(s["recall2"]), _cell(s["recall5"]), str(s["found_by_floor"]),
                  str(s["primitives"]), _cell(s["precision"]), str(s["spurious"]), "",
                  f"{s['floor_ok']}/{s['clips']}", _cell(s["h_err_mean"] * 100, "{:.1f}"),
                  _cell(s["top_over_mesh_abs"] * 100, "{:.1f}"), _cell(s["free_space_share"])])
    return lines


def markdown(report: dict) -> list[str]:
    out = ["## Real clips with known supports", "",
           "Recall of the supports within 2 / 5 cm (top within tolerance, most of our footprint on "
           "theirs; `by floor`: found as our floor), precision of our primitives (match within 5 cm), "
           "floor (ours, and the lowest stood-on level in brackets; `floor ok`: never above it), mean "
           "height error, and against the scene mesh: mean |top - mesh surface under it|, share of our "
           "box volume in free space. Definitions: docs/bench.md.", "",
           "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    out += ["| " + " | ".join(row) + " |" for row in rows_of(report)]
    out += [""] + [f"- {r['set']}/{r['clip']}: {r['unreadable']}" for r in report["clips"] if "unreadable" in r]
    pictures = [r["picture"] for r in report["clips"] if r.get("picture")]
    if pictures:
        out += [""] + [f"![{p}]({p})" for p in pictures]
    return out


def show(report: dict, console) -> None:
    from rich.table import Table
    table = Table(title="real clips with known supports")
    for name in HEADER:
        table.add_column(name, justify="left" if name == "clip" else "right")
    rows = rows_of(report)
    for i, row in enumerate(rows):
        if i == len(rows) - 1:
            table.add_section()
        table.add_row(*row)
    console.print(table)
    for r in report["clips"]:
        if "unreadable" in r:
            console.print(f"[yellow]not scored[/yellow] {r['set']}/{r['clip']}: {r['unreadable']}")
